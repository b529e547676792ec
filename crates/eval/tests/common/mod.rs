//! What the evaluation tests share: a random SPAN-Nav export bundle.

use std::path::{Path, PathBuf};

use burn::prelude::Device;
use data::{CameraSpec, GridSpec};
use model::qwen3vl::Qwen3VlConfig;
use model::span_nav::{Bundle, Robot, random_bundle};

/// The repository, found from the package directory cargo gives the running test (`env!`'s is
/// the one the binary was built in, which a target directory shared with another checkout can
/// hand back unchanged).
pub fn root() -> PathBuf {
    let package = std::env::var_os("CARGO_MANIFEST_DIR").expect("cargo test sets CARGO_MANIFEST_DIR");
    PathBuf::from(package).join("../..")
}

/// A random SPAN-Nav on the tiny VLM (`configs/vlm/tiny.json`) for `grid` and one camera,
/// exported to `dir` and loaded back (`model::span_nav::random_bundle`, seed 3).
pub fn bundle(grid: GridSpec, camera: CameraSpec, dir: &Path, device: &Device) -> Bundle {
    let vlm = Qwen3VlConfig::load(&root().join("configs/vlm/tiny.json")).unwrap();
    let robot = Robot { cameras: vec![camera], grid };
    random_bundle(&vlm, &robot, false, dir, device, 3).unwrap()
}
