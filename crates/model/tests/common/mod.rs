//! What the model tests share.

use std::path::PathBuf;

/// The repository, found from the package directory cargo gives the running test (`env!`'s is
/// the one the binary was built in, which a target directory shared with another checkout can
/// hand back unchanged).
pub fn repo() -> PathBuf {
    let package = std::env::var_os("CARGO_MANIFEST_DIR").expect("cargo test sets CARGO_MANIFEST_DIR");
    PathBuf::from(package).join("../..")
}
