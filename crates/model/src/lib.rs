//! span-nav's models on burn. The occupancy VQ-VAE lives in `occ-vqvae` and is re-exported here;
//! this crate adds what every burn binary of the workspace shares, starting with the choice of
//! backend.

pub mod backend;

pub use occ_vqvae;
