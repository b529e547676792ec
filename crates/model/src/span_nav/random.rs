//! A randomly initialised SPAN-Nav bundle, for the tests and benchmarks of the code that loads
//! bundles (the closed loop, the server): the cost of a real model of the same size, none of its
//! training.

use std::path::Path;

use burn::prelude::Device;
use occ_vqvae::model::VqVaeConfig;

use super::bundle::{Bundle, Robot, load_bundle, save_bundle};
use super::config::SpanNavConfig;
use super::model::SpanNav;
use crate::qwen3vl::{Qwen3VlConfig, tokenizer::word_level_json};

/// A random SPAN-Nav on `vlm` for `robot` (one view per camera), with a small VQ-VAE for its grid,
/// narrow projectors and a word-level tokenizer, exported to `dir/bundle` and loaded back.
/// `device` is seeded with `seed` first, so equal arguments give equal bundles.
pub fn random_bundle(
    vlm: &Qwen3VlConfig,
    robot: &Robot,
    stop_output: bool,
    dir: &Path,
    device: &Device,
    seed: u64,
) -> Result<Bundle, Box<dyn std::error::Error + Send + Sync>> {
    device.seed(seed);
    let [z, x, y] = robot.grid.shape_zxy();
    let vqvae = VqVaeConfig {
        height_slices: z,
        grid: [x, y],
        channels: 8,
        channel_mult: vec![1, 2],
        latent_dim: 4,
        codes: 16,
        ..VqVaeConfig::default()
    };
    let mut span = SpanNavConfig { views: robot.cameras.len(), ..SpanNavConfig::default() };
    span.projector.width = 16;
    span.projector.heads = 2;
    span.action_head.hidden = 32;
    span.action_head.stop = stop_output;
    let model = SpanNav::new(&span, vlm, &vqvae, device);
    std::fs::create_dir_all(dir)?;
    let tokenizer = dir.join("tokenizer-source.json");
    // The prompt's markup at the tiny VLM's ids, a few words of the prompts, and the digits and
    // words of the restated goal (`generate::goal_update`), so that goals reach the model.
    let specials = [
        ("<|im_start|>", 1),
        ("<|im_end|>", 2),
        ("<|vision_start|>", 3),
        ("<|vision_end|>", 4),
        ("<|image_pad|>", 5),
    ];
    let words = [
        "You", "are", "a", "robot", "Task", "go", "to", "the", "Goal", "m", "degrees", "left", "right",
        "ahead", "0", "1", "2", "3", "4", "5", "6", "7", "8", "9",
    ];
    std::fs::write(&tokenizer, word_level_json(&specials, &words))?;
    let bundle = dir.join("bundle");
    save_bundle(&model, &vqvae, robot, &tokenizer, &bundle)?;
    Ok(load_bundle(&bundle, device)?)
}
