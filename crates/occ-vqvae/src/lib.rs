//! The occupancy VQ-VAE of SPAN-Nav ("ED initialisation"): its losses and vector quantizer
//! first; the encoder, decoder and pretraining loop build on them.
//!
//! Occupancy tensors are `[batch, Z, X, Y]` (height slices as channels), 1 = occupied.

pub mod loss;
pub mod quantizer;
