//! The occupancy VQ-VAE of SPAN-Nav ("ED initialisation"): losses, vector quantizer,
//! encoder/decoder and the pretraining step; the `train vqvae` command drives them.
//!
//! Occupancy tensors are `[batch, Z, X, Y]` (height slices as channels), 1 = occupied.

pub mod conv;
pub mod conv_backend;
pub mod conv_kernel;
pub mod loss;
pub mod model;
pub mod norm;
pub mod pretrain;
pub mod quantizer;
