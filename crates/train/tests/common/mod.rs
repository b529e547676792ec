//! What the training tests share: a micro dataset generated once per test binary, and a lock for
//! runs that must be reproducible.

use std::path::PathBuf;
use std::sync::{Mutex, MutexGuard, OnceLock};

use data::generate::{DataConfig, generate};
use data::{AxisSpec, CameraMount, CameraSpec, GridSpec};

/// A 4 × 30 × 20 grid, one 16 × 16 camera, small indoor scenes only; `adjust` sets the rest.
pub fn micro_dataset(
    cell: &'static OnceLock<(tempfile::TempDir, PathBuf)>,
    adjust: fn(&mut DataConfig),
) -> PathBuf {
    cell.get_or_init(|| {
        let mut config = DataConfig {
            urban_scenes: 0,
            grid: GridSpec {
                x: AxisSpec::new(-2.0, 4.0, 0.2),
                y: AxisSpec::new(-2.0, 2.0, 0.2),
                z: AxisSpec::new(0.0, 1.6, 0.4),
            },
            cameras: vec![CameraSpec::from_hfov(
                "front",
                16,
                16,
                1.5,
                CameraMount { z: 0.5, ..Default::default() },
            )],
            ..DataConfig::default()
        };
        config.indoor.width = 6.0;
        config.indoor.depth = 5.0;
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
