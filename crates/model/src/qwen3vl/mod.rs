//! Qwen3-VL in burn, as transformers implements it (`Qwen3VLForConditionalGeneration`), loading
//! real HF model directories. `scripts/make_qwen3vl_fixtures.py` and the tests under
//! `crates/model/tests/` hold the port to transformers' logits.

pub mod config;
pub mod error;
pub mod layers;
pub mod load;
pub mod model;
pub mod position;
pub mod rope;
pub mod text;
pub mod vision;

pub use config::{Qwen3VlConfig, TextConfig, VisionConfig};
pub use error::{InputError, LoadError};
pub use load::{Checkpoint, load_model_dir, load_weights};
pub use model::{GenerateOptions, Qwen3Vl, Sampling, Visual};
pub use text::KvCache;
