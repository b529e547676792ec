//! span-nav's models on burn: the choice of backend every burn binary shares, and Qwen3-VL
//! (`qwen3vl`), the vision-language model SPAN-Nav extends, and SPAN-Nav itself (`span_nav`). The occupancy VQ-VAE lives in
//! `occ-vqvae` and is re-exported here. `attention` is the fused attention every attention layer
//! runs on the CPU backends, `gelu` the vision MLP's activation,
//! `norm` every LayerNorm and RMSNorm there, `rotary` every rotary position embedding and `swiglu` the
//! LLM's gated MLP activation.

pub mod attention;
pub mod attention_kernel;
pub mod backend;
pub mod gelu;
pub mod norm;
pub mod qwen3vl;
pub mod rotary;
pub mod span_nav;
pub mod swiglu;

pub use occ_vqvae;
