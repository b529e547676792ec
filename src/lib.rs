//! span-nav: a training framework for SPAN-Nav-style navigation models.
//!
//! This umbrella crate re-exports the `data` crate (the world, the planner and the dataset
//! format) for its end-to-end tests (`tests/`), which run the other crates' binaries.

pub use data;
