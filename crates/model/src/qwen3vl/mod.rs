//! Qwen3-VL in burn, as transformers implements it (`Qwen3VLForConditionalGeneration`), loading
//! real HF model directories, with its input side (`Qwen3VLProcessor`: image and video
//! preprocessing, the tokenizer, the chat template). `scripts/make_qwen3vl_fixtures.py`,
//! `scripts/make_qwen3vl_processor_fixtures.py` and the tests under `crates/model/tests/` hold
//! the port to transformers' outputs.

pub mod chat_template;
pub mod config;
pub mod error;
pub mod layers;
pub mod load;
pub mod model;
pub mod position;
pub mod preprocess;
pub mod processor;
pub mod resize;
pub mod rope;
pub mod save;
pub mod text;
pub mod tokenizer;
pub mod video;
pub mod vision;

pub use chat_template::{ChatOptions, ChatTemplate, Content, Message, Part};
pub use config::{Qwen3VlConfig, TextConfig, VisionConfig};
pub use error::{InputError, LoadError, SaveError};
pub use load::{Checkpoint, load_model_dir, load_weights};
pub use model::{GenerateOptions, Qwen3Vl, Sampling, Visual};
pub use preprocess::{ImageProcessor, PixelValues, VisionPreprocess};
pub use processor::{Encoded, Processor};
pub use save::save_weights;
pub use text::KvCache;
pub use tokenizer::Tokenizer;
pub use video::{ProcessedVideo, Video, VideoProcessor};
