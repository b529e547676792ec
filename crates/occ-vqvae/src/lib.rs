//! The occupancy VQ-VAE of SPAN-Nav ("ED initialisation"): losses, vector quantizer and the
//! encoder/decoder; the pretraining loop builds on them.
//!
//! Occupancy tensors are `[batch, Z, X, Y]` (height slices as channels), 1 = occupied.

pub mod loss;
pub mod model;
pub mod quantizer;
