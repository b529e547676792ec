//! What the evaluation tests share: a random SPAN-Nav export bundle.

use std::path::{Path, PathBuf};

use burn::prelude::Device;
use data::GridSpec;
use model::occ_vqvae::model::VqVaeConfig;
use model::qwen3vl::Qwen3VlConfig;
use model::span_nav::{Bundle, SpanNav, SpanNavConfig, load_bundle, save_bundle};

/// The repository, found from the package directory cargo gives the running test (`env!`'s is
/// the one the binary was built in, which a target directory shared with another checkout can
/// hand back unchanged).
pub fn root() -> PathBuf {
    let package = std::env::var_os("CARGO_MANIFEST_DIR").expect("cargo test sets CARGO_MANIFEST_DIR");
    PathBuf::from(package).join("../..")
}

/// A random SPAN-Nav on the tiny VLM (`configs/vlm/tiny.json`) with a small VQ-VAE for `grid`
/// and a word-level tokenizer, exported to `dir` and loaded back. `device` is seeded first.
pub fn random_bundle(root: &Path, grid: GridSpec, dir: &Path, device: &Device) -> Bundle {
    device.seed(3);
    let vlm = Qwen3VlConfig::load(&root.join("configs/vlm/tiny.json")).unwrap();
    let [z, x, y] = grid.shape_zxy();
    let vqvae = VqVaeConfig {
        height_slices: z,
        grid: [x, y],
        channels: 8,
        channel_mult: vec![1, 2],
        latent_dim: 4,
        codes: 16,
        ..VqVaeConfig::default()
    };
    let mut span = SpanNavConfig::default();
    span.projector.width = 16;
    span.projector.heads = 2;
    span.action_head.hidden = 32;
    let model = SpanNav::new(&span, &vlm, &vqvae, device);
    std::fs::create_dir_all(dir).unwrap();
    let tokenizer = dir.join("tokenizer-source.json");
    // A word-level tokenizer with the prompt's markup at the tiny VLM's ids.
    let specials = [
        ("<|im_start|>", 1),
        ("<|im_end|>", 2),
        ("<|vision_start|>", 3),
        ("<|vision_end|>", 4),
        ("<|image_pad|>", 5),
    ];
    let words = ["You", "are", "a", "robot", "Task", "go", "to", "the"];
    std::fs::write(&tokenizer, model::qwen3vl::tokenizer::word_level_json(&specials, &words)).unwrap();
    let bundle = dir.join("bundle");
    save_bundle(&model, &vqvae, &tokenizer, &bundle).unwrap();
    load_bundle(&bundle, device).unwrap()
}
