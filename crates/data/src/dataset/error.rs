//! Errors of the dataset reader, writer and validator: each names the file and the record.

use std::fmt;
use std::path::PathBuf;

/// Where in a file a problem is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Location {
    /// The file as a whole (its header, size or existence).
    File,
    /// A 1-based line of a JSON Lines file.
    Line(usize),
    /// An occupancy sample, by its 0-based sample index.
    Sample(u64),
}

impl fmt::Display for Location {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Location::File => Ok(()),
            Location::Line(line) => write!(f, "line {line}: "),
            Location::Sample(sample) => write!(f, "occupancy sample {sample}: "),
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    #[error("{}: {at}{source}", path.display())]
    Io { path: PathBuf, at: Location, source: std::io::Error },
    #[error("{}: {at}{message}", path.display())]
    Invalid { path: PathBuf, at: Location, message: String },
}

impl DatasetError {
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Self::Io { path: path.into(), at: Location::File, source }
    }

    pub fn invalid(path: impl Into<PathBuf>, at: Location, message: impl Into<String>) -> Self {
        Self::Invalid { path: path.into(), at, message: message.into() }
    }

    /// The file the problem is in.
    pub fn path(&self) -> &std::path::Path {
        match self {
            Self::Io { path, .. } | Self::Invalid { path, .. } => path,
        }
    }
}

impl DatasetError {
    /// Where in the file the problem is.
    pub fn location(&self) -> Location {
        match self {
            Self::Io { at, .. } | Self::Invalid { at, .. } => *at,
        }
    }
}
