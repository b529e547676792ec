//! `train vqvae`: pretraining of the occupancy VQ-VAE on a dataset's occupancy samples.

pub mod samples;
pub mod trainer;

pub use crate::config::{TrainConfig, VqVaeRun};
pub use trainer::{VqVaeArgs, VqVaeReport, run};
