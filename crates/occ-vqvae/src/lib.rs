//! The occupancy VQ-VAE of SPAN-Nav ("ED initialisation"): losses, vector quantizer,
//! encoder/decoder and the pretraining step; the `train vqvae` command drives them.
//!
//! Occupancy tensors are `[batch, Z, X, Y]` (height slices as channels), 1 = occupied.

pub mod allocator;
pub mod conv;
pub mod conv_kernel;
pub mod cpu_kernels;
pub mod loss;
pub mod loss_kernel;
pub mod matmul;
pub mod model;
pub mod norm;
pub mod norm_kernel;
pub mod pretrain;
pub mod quantizer;
pub mod scratch;
pub mod transpose;
pub mod vector_math;
