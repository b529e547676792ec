//! Durable writes, shared by every writer of the workspace: a file appears whole or not at all,
//! and once the call returns it survives a crash or a power cut. The content goes to a temporary
//! file beside the target (`.<name>.partial-<pid>`), which is flushed to disk (fsync), renamed over
//! the target, and the directory is flushed so the rename itself is on disk.

use std::fs::{self, File};
use std::io::{self, Write};
use std::path::{Path, PathBuf};

/// `e` with `path` in its message.
fn naming(path: &Path, e: io::Error) -> io::Error {
    io::Error::new(e.kind(), format!("{}: {e}", path.display()))
}

/// The temporary path beside `path` that [`write_with`] writes first.
fn partial_path(path: &Path) -> io::Result<PathBuf> {
    let name = path.file_name().and_then(|n| n.to_str()).ok_or_else(|| {
        io::Error::new(io::ErrorKind::InvalidInput, format!("{}: no file name", path.display()))
    })?;
    Ok(path.with_file_name(format!(".{name}.partial-{}", std::process::id())))
}

/// Removes the temporary copies `.{name}.partial-{pid}[.…]` (files or directories) in `dir` that
/// writers of killed processes left, where `/proc` tells which processes live (elsewhere they are
/// kept). It assumes the writers share one PID namespace (not containers sharing a volume). Every writer of `name` calls it before it writes, so a kill leaves no such file past
/// the next write.
pub fn remove_stale_partials(dir: &Path, name: &str) -> io::Result<()> {
    if !Path::new("/proc/self").exists() {
        return Ok(());
    }
    let dir = if dir.as_os_str().is_empty() { Path::new(".") } else { dir };
    let prefix = format!(".{name}.partial-");
    for entry in fs::read_dir(dir).map_err(|e| naming(dir, e))?.flatten() {
        let file_name = entry.file_name();
        let Some(rest) = file_name.to_str().and_then(|n| n.strip_prefix(&prefix)) else { continue };
        // `PID`, or `PID.…` for a file the encoder wrote beside its own target (burn's stores
        // write `<target>.<pid>-<n>.tmp` and rename it).
        let pid = rest.split_once('.').map_or(rest, |(pid, _)| pid);
        if pid.parse::<u32>().is_ok() && !Path::new("/proc").join(pid).exists() {
            let path = entry.path();
            let removed = if path.is_dir() { fs::remove_dir_all(&path) } else { fs::remove_file(&path) };
            // Another writer may have removed it first.
            match removed {
                Err(e) if e.kind() != io::ErrorKind::NotFound => return Err(naming(&path, e)),
                _ => {}
            }
        }
    }
    Ok(())
}

/// Flushes the directory `dir` (its entries: a rename or a new file in it) to disk.
pub fn sync_dir(dir: &Path) -> io::Result<()> {
    let dir = if dir.as_os_str().is_empty() { Path::new(".") } else { dir };
    File::open(dir).and_then(|d| d.sync_all()).map_err(|e| naming(dir, e))
}

fn parent(path: &Path) -> &Path {
    path.parent().unwrap_or(Path::new("."))
}

/// Writes `bytes` to `path` durably.
pub fn write_file(path: &Path, bytes: &[u8]) -> io::Result<()> {
    write_with(path, |tmp| {
        let mut file = File::create(tmp)?;
        file.write_all(bytes)
    })
}

/// Writes `path` durably with `write`, which creates the file it is given (an encoder that saves
/// to a path); on error the temporary file is removed and `path` is left as it was.
pub fn write_with(path: &Path, write: impl FnOnce(&Path) -> io::Result<()>) -> io::Result<()> {
    let tmp = partial_path(path)?;
    if let Some(name) = path.file_name().and_then(|n| n.to_str()) {
        remove_stale_partials(parent(path), name)?;
    }
    let result =
        write(&tmp).and_then(|()| File::open(&tmp)?.sync_all()).and_then(|()| fs::rename(&tmp, path));
    if let Err(e) = result {
        let _ = fs::remove_file(&tmp);
        return Err(naming(path, e));
    }
    sync_dir(parent(path))
}

/// Flushes every file under `dir` and every directory, `dir` included, to disk.
pub fn sync_tree(dir: &Path) -> io::Result<()> {
    for entry in fs::read_dir(dir).map_err(|e| naming(dir, e))? {
        let path = entry.map_err(|e| naming(dir, e))?.path();
        if path.is_dir() {
            sync_tree(&path)?;
        } else {
            File::open(&path).and_then(|f| f.sync_all()).map_err(|e| naming(&path, e))?;
        }
    }
    sync_dir(dir)
}

/// Moves the complete directory `staging` to `target` durably (its files flushed first). An
/// existing `target` is first renamed aside to `<target>.old` and removed only once `staging` is
/// in place, so at every moment the old or the new copy is whole on disk under one of the two
/// names (a `<target>.old` left by a stopped call is that whole copy until this one succeeds).
pub fn replace_dir(staging: &Path, target: &Path) -> io::Result<()> {
    sync_tree(staging)?;
    let old = target
        .with_file_name(format!("{}.old", target.file_name().and_then(|n| n.to_str()).unwrap_or("dir")));
    if target.exists() {
        // The target is whole: an older copy aside (a re-save stopped before) can go.
        if old.exists() {
            fs::remove_dir_all(&old).map_err(|e| naming(&old, e))?;
        }
        fs::rename(target, &old).map_err(|e| naming(target, e))?;
    }
    fs::rename(staging, target).map_err(|e| naming(target, e))?;
    sync_dir(parent(target))?;
    if old.exists() {
        fs::remove_dir_all(&old).map_err(|e| naming(&old, e))?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_file_is_replaced_whole_and_a_failed_write_leaves_the_old_one() {
        let tmp = tempfile::tempdir().unwrap();
        let path = tmp.path().join("report.json");
        write_file(&path, b"one").unwrap();
        write_file(&path, b"two").unwrap();
        assert_eq!(fs::read(&path).unwrap(), b"two");
        let e = write_with(&path, |tmp| {
            fs::write(tmp, b"half")?;
            Err(io::Error::other("the encoder failed"))
        })
        .unwrap_err();
        assert!(e.to_string().contains("report.json") && e.to_string().contains("encoder failed"), "{e}");
        assert_eq!(fs::read(&path).unwrap(), b"two");
        let left: Vec<_> = fs::read_dir(tmp.path()).unwrap().map(|e| e.unwrap().file_name()).collect();
        assert_eq!(left, ["report.json"], "no temporary file is left");
    }

    #[test]
    fn a_killed_writers_temporary_file_goes_with_the_next_write() {
        let tmp = tempfile::tempdir().unwrap();
        let path = tmp.path().join("metrics.jsonl");
        // No pid exceeds the kernel's limit (2^22); process 1 lives as long as the machine.
        let (dead, live) =
            (tmp.path().join(".metrics.jsonl.partial-4999999"), tmp.path().join(".metrics.jsonl.partial-1"));
        // And what an encoder writing the dead temporary file left beside it.
        let dead_encoder = tmp.path().join(".metrics.jsonl.partial-4999999.4999999-1.tmp");
        fs::write(&dead, b"half").unwrap();
        fs::write(&dead_encoder, b"half").unwrap();
        fs::write(&live, b"busy").unwrap();
        write_file(&path, b"whole").unwrap();
        assert!(!dead.exists() && !dead_encoder.exists() && live.exists());
        assert_eq!(fs::read(&path).unwrap(), b"whole");
    }

    #[test]
    fn a_directory_is_replaced_with_the_old_copy_kept_until_the_new_is_in_place() {
        let tmp = tempfile::tempdir().unwrap();
        let (staging, target) = (tmp.path().join("step.partial"), tmp.path().join("step"));
        fs::create_dir_all(target.join("sub")).unwrap();
        fs::write(target.join("sub/model.bpk"), b"old").unwrap();
        fs::create_dir_all(staging.join("sub")).unwrap();
        fs::write(staging.join("sub/model.bpk"), b"new").unwrap();
        // A crash between the two renames leaves the old copy whole beside the target.
        fs::create_dir_all(tmp.path().join("step.old")).unwrap();
        replace_dir(&staging, &target).unwrap();
        assert_eq!(fs::read(target.join("sub/model.bpk")).unwrap(), b"new");
        assert!(!staging.exists() && !tmp.path().join("step.old").exists());
        // Into an empty place, too.
        let fresh = tmp.path().join("fresh");
        fs::create_dir(tmp.path().join("s2")).unwrap();
        replace_dir(&tmp.path().join("s2"), &fresh).unwrap();
        assert!(fresh.is_dir());
    }
}
