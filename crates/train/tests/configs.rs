//! The committed training configs parse, validate and build their models, so they cannot rot.

use std::path::Path;

use burn::prelude::*;
use data::config::load_toml;
use model::qwen3vl::Qwen3VlConfig;
use model::span_nav::SpanNav;
use train::config::TrainConfig;

fn root() -> &'static Path {
    Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../.."))
}

#[test]
fn the_paper_scale_config_builds_at_two_layers() {
    let config: TrainConfig = load_toml(&root().join("configs/span-nav-2b.toml")).unwrap();
    assert!(config.stage1.gradient_checkpointing && config.stage2.gradient_checkpointing);
    assert!(config.vlm.weights.is_some());
    let mut vlm = Qwen3VlConfig::load(&root().join(&config.vlm.config)).unwrap();
    assert_eq!((vlm.text.hidden_size, vlm.text.num_hidden_layers, vlm.vision.depth), (2048, 28, 24));
    vlm.text.num_hidden_layers = 2;
    vlm.vision.depth = 2;
    vlm.vision.deepstack_visual_indexes = vec![0, 1];
    vlm.check().unwrap();
    let model = SpanNav::new(&config.span_nav, &vlm, &config.vqvae.model, &Device::flex());
    assert_eq!(model.vlm.model.language_model.layers.len(), 2);
    assert_eq!(model.latent, [64, 30, 20]);
    assert_eq!(model.action_query.dims(), [1, 2048]);
}

#[test]
fn the_tiny_config_builds() {
    let config: TrainConfig = load_toml(&root().join("configs/tiny.toml")).unwrap();
    let vlm = Qwen3VlConfig::load(&root().join(&config.vlm.config)).unwrap();
    let model = SpanNav::new(&config.span_nav, &vlm, &config.vqvae.model, &Device::flex());
    assert_eq!(model.config.waypoints, 8);
    // The tiny grid's 60 × 40 cells, downsampled twice.
    assert_eq!(model.latent, [32, 15, 10]);
}
