//! span-nav: a training framework for SPAN-Nav-style navigation models.
//!
//! This umbrella crate re-exports the workspace crates so that end-to-end tests (in `tests/`)
//! and downstream users can reach the whole pipeline through one dependency.

pub use data;
