//! `train vlm-pretrain`: world pretraining, the stand-in for internet pretraining where no
//! pretrained Qwen3-VL checkpoint is at hand. The configured Qwen3-VL (vision tower, merger,
//! LLM) learns the world it will navigate from the dense labels the simulator gives for free:
//! each vision patch's depth, the bird's-eye occupancy around the robot from its current frames,
//! the dataset's QA, and which walk a VLN instruction describes. The result is an HF-layout
//! directory that `[vlm] weights` loads as it loads a real checkpoint (`docs/training.md`).

pub mod rows;
pub mod targets;
pub mod trainer;

pub use trainer::{WorldArgs, WorldModel, WorldReport, run};
