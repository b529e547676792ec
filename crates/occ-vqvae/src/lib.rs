//! The occupancy VQ-VAE of SPAN-Nav ("ED initialisation"): its losses first; the encoder,
//! quantizer, decoder and pretraining loop build on them.
//!
//! Occupancy tensors are `[batch, Z, X, Y]` (height slices as channels), 1 = occupied.

pub mod loss;
