//! TOML config loading and validation, from `span-config` (its own crate so that the crates
//! with burn can use it without depending on all of `data`); re-exported here, where every
//! config of this crate and its dependents has long found it.

pub use span_config::*;
