//! span-nav's models on burn: the choice of backend every burn binary shares, and Qwen3-VL
//! (`qwen3vl`), the vision-language model SPAN-Nav extends. The occupancy VQ-VAE lives in
//! `occ-vqvae` and is re-exported here.

pub mod backend;
pub mod qwen3vl;

pub use occ_vqvae;
