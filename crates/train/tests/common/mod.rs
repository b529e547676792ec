//! What the training tests share: a micro dataset generated once per test binary, and a lock for
//! runs that must be reproducible.

use std::path::PathBuf;
use std::sync::{Mutex, MutexGuard, OnceLock};

use data::generate::{DataConfig, generate};

/// `DataConfig::micro` generated once per test binary; `adjust` sets the rest.
pub fn micro_dataset(
    cell: &'static OnceLock<(tempfile::TempDir, PathBuf)>,
    adjust: fn(&mut DataConfig),
) -> PathBuf {
    cell.get_or_init(|| {
        let mut config = DataConfig::micro();
        adjust(&mut config);
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join("micro");
        generate(&config, &dir, &|_| {}).unwrap();
        (tmp, dir)
    })
    .1
    .clone()
}

/// burn's CPU generator is shared by the whole process: runs that must be reproducible take
/// turns.
pub fn serial() -> MutexGuard<'static, ()> {
    static LOCK: Mutex<()> = Mutex::new(());
    LOCK.lock().unwrap_or_else(|e| e.into_inner())
}
