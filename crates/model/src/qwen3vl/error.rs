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

/// Failures to write a model's files, naming the file.
#[derive(Debug, thiserror::Error)]
pub enum SaveError {
    #[error("{}: cannot write: {source}", path.display())]
    Io { path: PathBuf, source: std::io::Error },
    /// A tensor the weights format refuses (its shape or bytes), or the file's encoding.
    #[error("{}: cannot write the weights: {message}", path.display())]
    Weights { path: PathBuf, message: String },
}

impl SaveError {
    pub fn io(path: &Path, source: std::io::Error) -> Self {
        Self::Io { path: path.to_owned(), source }
    }

    pub fn weights(path: &Path, message: impl Into<String>) -> Self {
        Self::Weights { path: path.to_owned(), message: message.into() }
    }
}

/// Inputs that do not fit the model, by what was wrong; each message names the input and what
/// was expected.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum InputError {
    /// Text the tokenizer or the chat template cannot turn into ids, or ids it cannot decode.
    #[error("{0}")]
    Text(String),
    /// Token ids: the rows, the vocabulary, placeholders against the images and videos given.
    #[error("{0}")]
    Tokens(String),
    /// An image the processor cannot take (empty, too small, too elongated).
    #[error("{0}")]
    Image(String),
    /// A video the processor cannot take (no frames, frame sizes, frame rate, timestamps).
    #[error("{0}")]
    Video(String),
    /// Patches and grids given to the vision tower.
    #[error("{0}")]
    Vision(String),
    /// SPAN-Nav's inputs: rows, frames and cameras, forcing, latents.
    #[error("{0}")]
    Navigation(String),
}

impl InputError {
    pub fn text(message: impl Into<String>) -> Self {
        Self::Text(message.into())
    }

    pub fn tokens(message: impl Into<String>) -> Self {
        Self::Tokens(message.into())
    }

    pub fn image(message: impl Into<String>) -> Self {
        Self::Image(message.into())
    }

    pub fn video(message: impl Into<String>) -> Self {
        Self::Video(message.into())
    }

    pub fn vision(message: impl Into<String>) -> Self {
        Self::Vision(message.into())
    }

    pub fn navigation(message: impl Into<String>) -> Self {
        Self::Navigation(message.into())
    }

    /// What was wrong, in words.
    pub fn message(&self) -> &str {
        match self {
            Self::Text(m)
            | Self::Tokens(m)
            | Self::Image(m)
            | Self::Video(m)
            | Self::Vision(m)
            | Self::Navigation(m) => m,
        }
    }
}
