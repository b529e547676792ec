//! Checkpoint directories `checkpoints/step-00000100/`, written atomically (a staging directory
//! renamed into place, so a kill never leaves a half checkpoint) and pruned to the last `k`.
//!
//! Each holds what its writer puts there; the trainers write `model.bpk` (burnpack: the weights
//! with their parameter ids, which the optimizer state is keyed by), `optimizer.bpk`,
//! `state.json` ([`TrainState`]) and `config.toml` as used.

use std::fs;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};

const PREFIX: &str = "step-";
const STAGING_SUFFIX: &str = ".partial";
/// Where `data::durable::replace_dir` keeps a checkpoint while its re-save moves into place.
const OLD_SUFFIX: &str = ".old";

/// Where a run stands: enough to continue it exactly.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainState {
    /// Optimisation steps done.
    pub step: u64,
    /// The epoch the next step belongs to.
    pub epoch: u64,
    /// The next batch's index within its epoch (the data cursor).
    pub batch_in_epoch: u64,
    /// The run's seed: with `step` it fixes the data order and every random choice to come.
    pub seed: u64,
}

impl TrainState {
    pub const FILE: &'static str = "state.json";

    pub fn load(dir: &Path) -> Result<Self> {
        let path = dir.join(Self::FILE);
        let text = fs::read_to_string(&path).with_context(|| format!("{}: cannot read", path.display()))?;
        serde_json::from_str(&text).with_context(|| format!("{}: malformed training state", path.display()))
    }

    pub fn save(&self, dir: &Path) -> Result<()> {
        let path = dir.join(Self::FILE);
        fs::write(&path, serde_json::to_string_pretty(self)? + "\n")
            .with_context(|| format!("{}: cannot write", path.display()))
    }
}

/// The `checkpoints/` directory of a run.
#[derive(Debug, Clone)]
pub struct Checkpoints {
    dir: PathBuf,
    keep: usize,
}

impl Checkpoints {
    /// Checkpoints under `dir`, keeping the last `keep` (at least one).
    pub fn new(dir: impl Into<PathBuf>, keep: usize) -> Self {
        Self { dir: dir.into(), keep: keep.max(1) }
    }

    fn path_of(&self, step: u64) -> PathBuf {
        self.dir.join(format!("{PREFIX}{step:08}"))
    }

    /// Writes checkpoint `step` with `write(staging_dir)`, moves it into place, then removes the
    /// oldest beyond `keep`. On error nothing is left but the earlier checkpoints.
    pub fn save(&self, step: u64, write: impl FnOnce(&Path) -> Result<()>) -> Result<PathBuf> {
        fs::create_dir_all(&self.dir).with_context(|| format!("{}: cannot create", self.dir.display()))?;
        let target = self.path_of(step);
        let staging = self.dir.join(format!("{PREFIX}{step:08}{STAGING_SUFFIX}"));
        if staging.exists() {
            fs::remove_dir_all(&staging).with_context(|| format!("{}: cannot remove", staging.display()))?;
        }
        fs::create_dir(&staging).with_context(|| format!("{}: cannot create", staging.display()))?;
        if let Err(e) = write(&staging) {
            let _ = fs::remove_dir_all(&staging);
            return Err(e.context(format!("writing checkpoint {}", target.display())));
        }
        // Flushed, then swapped in with the old copy kept aside until the new one is in place.
        data::durable::replace_dir(&staging, &target).context("cannot move the checkpoint into place")?;
        let all = self.list()?;
        for (_, old) in &all[..all.len().saturating_sub(self.keep)] {
            fs::remove_dir_all(old).with_context(|| format!("{}: cannot remove", old.display()))?;
        }
        Ok(target)
    }

    /// Complete checkpoints, oldest first. Staging directories of interrupted saves are skipped.
    pub fn list(&self) -> Result<Vec<(u64, PathBuf)>> {
        if !self.dir.exists() {
            return Ok(Vec::new());
        }
        let mut found = Vec::new();
        for entry in
            fs::read_dir(&self.dir).with_context(|| format!("{}: cannot list", self.dir.display()))?
        {
            let entry = entry.with_context(|| format!("{}: cannot list", self.dir.display()))?;
            let name = entry.file_name();
            let Some(step) = name.to_str().and_then(|n| n.strip_prefix(PREFIX)) else { continue };
            if let Ok(step) = step.parse::<u64>() {
                found.push((step, entry.path()));
            } else if let Some(old) = step.strip_suffix(OLD_SUFFIX).and_then(|s| s.parse::<u64>().ok()) {
                // A re-save of `old` stopped between its two renames: the old copy, whole, until
                // the new one is in place.
                if !self.path_of(old).exists() {
                    found.push((old, entry.path()));
                }
            }
        }
        found.sort();
        Ok(found)
    }

    /// The newest complete checkpoint.
    pub fn latest(&self) -> Result<Option<(u64, PathBuf)>> {
        Ok(self.list()?.pop())
    }
}

#[cfg(test)]
mod tests {
    use anyhow::bail;

    use super::*;

    fn write_marker(step: u64) -> impl FnOnce(&Path) -> Result<()> {
        move |dir| Ok(fs::write(dir.join("marker"), step.to_string())?)
    }

    #[test]
    fn keeps_the_last_k_in_step_order() {
        let tmp = tempfile::tempdir().unwrap();
        let ck = Checkpoints::new(tmp.path().join("checkpoints"), 2);
        assert!(ck.latest().unwrap().is_none());
        for step in [5, 10, 100, 20] {
            ck.save(step, write_marker(step)).unwrap();
        }
        let steps: Vec<u64> = ck.list().unwrap().into_iter().map(|(s, _)| s).collect();
        assert_eq!(steps, vec![20, 100]);
        let (step, path) = ck.latest().unwrap().unwrap();
        assert_eq!(step, 100);
        assert_eq!(fs::read_to_string(path.join("marker")).unwrap(), "100");
    }

    #[test]
    fn a_failed_write_leaves_only_the_earlier_checkpoints() {
        let tmp = tempfile::tempdir().unwrap();
        let ck = Checkpoints::new(tmp.path(), 3);
        ck.save(1, write_marker(1)).unwrap();
        let err = ck
            .save(2, |dir| {
                fs::write(dir.join("half"), "x")?;
                bail!("disk full")
            })
            .unwrap_err();
        assert!(format!("{err:#}").contains("disk full"));
        let names: Vec<String> = fs::read_dir(tmp.path())
            .unwrap()
            .map(|e| e.unwrap().file_name().into_string().unwrap())
            .collect();
        assert_eq!(names, vec!["step-00000001".to_owned()]);
    }

    #[test]
    fn interrupted_staging_directories_are_ignored_and_replaced() {
        let tmp = tempfile::tempdir().unwrap();
        let ck = Checkpoints::new(tmp.path(), 3);
        fs::create_dir(tmp.path().join("step-00000007.partial")).unwrap();
        assert!(ck.latest().unwrap().is_none());
        ck.save(7, write_marker(7)).unwrap();
        assert_eq!(ck.latest().unwrap().unwrap().0, 7);
        assert!(!tmp.path().join("step-00000007.partial").exists());
    }

    #[test]
    fn a_re_save_stopped_between_its_renames_keeps_the_old_copy() {
        let tmp = tempfile::tempdir().unwrap();
        let ck = Checkpoints::new(tmp.path(), 3);
        ck.save(4, write_marker(4)).unwrap();
        // The state a kill between `replace_dir`'s two renames leaves: the old copy aside, the
        // new one still staged.
        fs::rename(tmp.path().join("step-00000004"), tmp.path().join("step-00000004.old")).unwrap();
        fs::create_dir(tmp.path().join("step-00000004.partial")).unwrap();
        let (step, path) = ck.latest().unwrap().unwrap();
        assert_eq!((step, path.file_name().unwrap().to_str().unwrap()), (4, "step-00000004.old"));
        assert_eq!(fs::read_to_string(path.join("marker")).unwrap(), "4");
        // Saving the step again puts it in place and clears both.
        ck.save(4, write_marker(4)).unwrap();
        let names: Vec<String> = fs::read_dir(tmp.path())
            .unwrap()
            .map(|e| e.unwrap().file_name().into_string().unwrap())
            .collect();
        assert_eq!(names, ["step-00000004"]);
    }

    #[test]
    fn state_round_trips_and_names_its_file_when_malformed() {
        let tmp = tempfile::tempdir().unwrap();
        let state = TrainState { step: 12, epoch: 1, batch_in_epoch: 4, seed: 9 };
        state.save(tmp.path()).unwrap();
        assert_eq!(TrainState::load(tmp.path()).unwrap(), state);
        fs::write(tmp.path().join("state.json"), "{\"step\": 1}").unwrap();
        let err = format!("{:#}", TrainState::load(tmp.path()).unwrap_err());
        assert!(err.contains("state.json") && err.contains("missing field"), "{err}");
    }
}
