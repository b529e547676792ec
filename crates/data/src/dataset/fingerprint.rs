//! A dataset's fingerprint: the SHA-256 of the files that say what it holds (the manifest, the
//! episode and QA records, the occupancy index) and its counts. A run directory keeps the
//! fingerprint of the dataset it trained on, so that resuming against a dataset that changed
//! since is refused with what changed named.

use std::fs::File;
use std::path::Path;

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use super::{Counts, DatasetError, EPISODES_FILE, MANIFEST_FILE, Manifest, OCCUPANCY_INDEX_FILE, QA_FILE};

/// The fingerprinted files, in the order [`Fingerprint::files`] lists them.
const FILES: [&str; 4] = [MANIFEST_FILE, EPISODES_FILE, QA_FILE, OCCUPANCY_INDEX_FILE];

/// What identifies a dataset's contents.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Fingerprint {
    pub counts: Counts,
    /// `(file name, lowercase hex SHA-256)` of each fingerprinted file.
    pub files: Vec<(String, String)>,
}

impl Fingerprint {
    /// The fingerprint of the dataset in `root`; a missing, unreadable or malformed file is an
    /// error naming it.
    pub fn of(root: &Path) -> Result<Self, DatasetError> {
        let manifest = Manifest::load(&root.join(MANIFEST_FILE))?;
        let files = FILES
            .iter()
            .map(|name| Ok((name.to_string(), sha256_hex(&root.join(name))?)))
            .collect::<Result<_, DatasetError>>()?;
        Ok(Self { counts: manifest.counts, files })
    }

    /// What differs from `earlier`, one phrase per difference (empty when they are equal).
    pub fn changes_since(&self, earlier: &Fingerprint) -> Vec<String> {
        let mut changes = Vec::new();
        if self.counts != earlier.counts {
            changes.push(format!("counts {:?}, were {:?}", self.counts, earlier.counts));
        }
        for (name, hash) in &self.files {
            match earlier.files.iter().find(|(n, _)| n == name) {
                Some((_, was)) if was == hash => {}
                Some((_, was)) => changes.push(format!("{name} has SHA-256 {hash}, was {was}")),
                None => changes.push(format!("{name} was not fingerprinted before")),
            }
        }
        changes
    }
}

/// The lowercase hex SHA-256 of the file at `path`.
fn sha256_hex(path: &Path) -> Result<String, DatasetError> {
    let io = |e: std::io::Error| DatasetError::io(path, e);
    let mut hasher = Sha256::new();
    std::io::copy(&mut File::open(path).map_err(io)?, &mut hasher).map_err(io)?;
    Ok(hasher.finalize().iter().map(|b| format!("{b:02x}")).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_hash_is_sha256() {
        let tmp = tempfile::tempdir().unwrap();
        let path = tmp.path().join("abc");
        std::fs::write(&path, "abc").unwrap();
        // FIPS 180-2's test vector for "abc".
        assert_eq!(
            sha256_hex(&path).unwrap(),
            "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
        );
        let err = sha256_hex(&tmp.path().join("missing")).unwrap_err().to_string();
        assert!(err.contains("missing"), "{err}");
    }
}
