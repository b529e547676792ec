//! TOML configs: serde with `deny_unknown_fields` on every config struct, validated once at load.
//!
//! Errors name the file and the key: parse errors carry the TOML line and column of the offending
//! key, validation errors carry the dotted key path (`grid.x.resolution`).

use std::fmt;
use std::path::{Path, PathBuf};

use serde::de::DeserializeOwned;

/// A config value that parsed but is not acceptable, with the dotted key path that holds it.
#[derive(Debug, Clone, PartialEq)]
pub struct Invalid {
    /// Dotted path of the offending key, relative to the struct that was validated.
    pub key: String,
    /// What was expected.
    pub message: String,
}

impl Invalid {
    pub fn new(key: impl Into<String>, message: impl Into<String>) -> Self {
        Self { key: key.into(), message: message.into() }
    }

    /// The same problem seen from a struct that holds the validated one under `prefix`.
    pub fn within(self, prefix: &str) -> Self {
        let key = if self.key.is_empty() { prefix.to_owned() } else { format!("{prefix}.{}", self.key) };
        Self { key, ..self }
    }
}

impl fmt::Display for Invalid {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "key `{}`: {}", self.key, self.message)
    }
}

impl std::error::Error for Invalid {}

/// Checks that a parsed config is usable; implemented by every config struct.
pub trait Validate {
    fn validate(&self) -> Result<(), Invalid>;
}

#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("{}: cannot read config: {source}", path.display())]
    Read { path: PathBuf, source: std::io::Error },
    #[error("{}: {message}", path.display())]
    Parse { path: PathBuf, message: String },
    #[error("{}: {invalid}", path.display())]
    Invalid { path: PathBuf, invalid: Invalid },
}

/// Reads, parses and validates a TOML config file.
pub fn load_toml<T: DeserializeOwned + Validate>(path: &Path) -> Result<T, ConfigError> {
    let text = std::fs::read_to_string(path)
        .map_err(|source| ConfigError::Read { path: path.to_owned(), source })?;
    parse_toml(&text, path)
}

/// Parses and validates TOML text; `origin` names where it came from in errors.
pub fn parse_toml<T: DeserializeOwned + Validate>(text: &str, origin: &Path) -> Result<T, ConfigError> {
    let value: T = toml::from_str(text).map_err(|e| ConfigError::Parse {
        path: origin.to_owned(),
        message: e.to_string().trim_end().to_owned(),
    })?;
    value.validate().map_err(|invalid| ConfigError::Invalid { path: origin.to_owned(), invalid })?;
    Ok(value)
}

/// Fails with the first key whose count is zero.
pub fn require_counts<N: Copy + Default + PartialEq>(counts: &[(&str, N)]) -> Result<(), Invalid> {
    match counts.iter().find(|&&(_, n)| n == N::default()) {
        Some(&(key, _)) => Err(Invalid::new(key, "expected at least 1, got 0")),
        None => Ok(()),
    }
}

/// Fails with `key` unless `value` is finite.
pub fn require_finite(key: &str, value: f64) -> Result<(), Invalid> {
    if value.is_finite() {
        Ok(())
    } else {
        Err(Invalid::new(key, format!("expected a finite number, got {value}")))
    }
}

/// Fails with the first key whose value is not finite and strictly positive.
pub fn require_positive_all(values: &[(&str, f64)]) -> Result<(), Invalid> {
    values.iter().try_for_each(|&(key, value)| require_positive(key, value))
}

/// Fails with `key` unless `value` is finite and strictly positive.
pub fn require_positive(key: &str, value: f64) -> Result<(), Invalid> {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        Err(Invalid::new(key, format!("expected a finite number > 0, got {value}")))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_first_zero_count_is_named() {
        assert!(require_counts(&[("a", 1usize), ("b", 2)]).is_ok());
        let e = require_counts(&[("a", 3u64), ("b", 0), ("c", 0)]).unwrap_err();
        assert_eq!((e.key.as_str(), e.message.as_str()), ("b", "expected at least 1, got 0"));
    }
}
