//! Errors of loading and running Qwen3-VL. Each names the file or the input and what was
//! expected.

use std::path::{Path, PathBuf};

#[derive(Debug, thiserror::Error)]
pub enum LoadError {
    #[error("{}: {source}", path.display())]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{}: {message}", path.display())]
    Config { path: PathBuf, message: String },
    #[error("{}: {message}", path.display())]
    Safetensors { path: PathBuf, message: String },
    /// Every missing, unexpected and mis-shaped tensor of a checkpoint, at once.
    #[error("{}: the checkpoint does not fit the model:\n  {}", dir.display(), problems.join("\n  "))]
    Tensors { dir: PathBuf, problems: Vec<String> },
}

impl LoadError {
    pub fn io(path: &Path, source: std::io::Error) -> Self {
        Self::Io { path: path.to_owned(), source }
    }

    pub fn config(path: &Path, message: impl Into<String>) -> Self {
        Self::Config { path: path.to_owned(), message: message.into() }
    }

    pub fn safetensors(path: &Path, message: impl Into<String>) -> Self {
        Self::Safetensors { path: path.to_owned(), message: message.into() }
    }
}

/// Inputs that do not fit the model (token counts, grids, shapes).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{0}")]
pub struct InputError(pub String);

impl InputError {
    pub fn new(message: impl Into<String>) -> Self {
        Self(message.into())
    }
}
