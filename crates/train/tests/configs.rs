//! The committed training configs parse, validate and build their models, so they cannot rot.

use std::path::{Path, PathBuf};

use burn::prelude::*;
use data::config::load_toml;
use model::qwen3vl::Qwen3VlConfig;
use model::span_nav::SpanNav;
use train::config::TrainConfig;

/// The repository, found from the package directory cargo gives the running test (`env!`'s is
/// the one the binary was built in, which a target directory shared with another checkout can
/// hand back unchanged). Not in `common`: this file needs nothing else of it.
fn repo() -> PathBuf {
    let package = std::env::var_os("CARGO_MANIFEST_DIR").expect("cargo test sets CARGO_MANIFEST_DIR");
    PathBuf::from(package).join("../..")
}

#[test]
fn the_paper_scale_config_builds_at_two_layers() {
    let config: TrainConfig = load_toml(&repo().join("configs/span-nav-2b.toml")).unwrap();
    assert!(config.stage1.gradient_checkpointing && config.stage2.gradient_checkpointing);
    assert!(config.vlm.weights.is_some());
    let mut vlm = Qwen3VlConfig::load(&repo().join(&config.vlm.config)).unwrap();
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
    let config: TrainConfig = load_toml(&repo().join("configs/tiny.toml")).unwrap();
    let vlm = Qwen3VlConfig::load(&repo().join(&config.vlm.config)).unwrap();
    let model = SpanNav::new(&config.span_nav, &vlm, &config.vqvae.model, &Device::flex());
    assert_eq!(model.config.waypoints, 8);
    // The tiny grid's 60 × 40 cells, downsampled twice.
    assert_eq!(model.latent, [32, 15, 10]);
}

/// The larger VLM measured on the small world (docs/evaluation.md, "A model size, measured")
/// builds with the small config's SpanNav.
#[test]
fn the_small_vlm_builds_with_the_small_config() {
    let config: TrainConfig = load_toml(&repo().join("configs/small.toml")).unwrap();
    let vlm = Qwen3VlConfig::load(&repo().join("configs/vlm/small.json")).unwrap();
    vlm.check().unwrap();
    assert_eq!((vlm.text.hidden_size, vlm.text.num_hidden_layers, vlm.vision.depth), (128, 4, 4));
    let model = SpanNav::new(&config.span_nav, &vlm, &config.vqvae.model, &Device::flex());
    assert_eq!(model.action_query.dims(), [1, 128]);
}

#[test]
fn the_small_config_is_the_tiny_model_with_longer_schedules_and_larger_batches() {
    let tiny: TrainConfig = load_toml(&repo().join("configs/tiny.toml")).unwrap();
    let mut small: TrainConfig = load_toml(&repo().join("configs/small.toml")).unwrap();
    assert_eq!(small.dataset, Path::new("data/small"));
    assert!(small.stage1.steps > tiny.stage1.steps && small.stage2.steps > tiny.stage2.steps);
    // Undo the documented differences; everything else must be the tiny config's.
    small.dataset = tiny.dataset.clone();
    small.vqvae.steps = tiny.vqvae.steps;
    small.stage1.vqvae_from = tiny.stage1.vqvae_from.clone();
    assert_eq!(small.vlm.weights.as_deref(), Some(Path::new("runs/small/vlm")));
    assert_eq!(tiny.vlm.weights.as_deref(), Some(Path::new("runs/vlm")));
    small.vlm.weights = tiny.vlm.weights.clone();
    // The three departures measured on the small world (docs/evaluation.md), which the demo
    // sets too: the stop output, the stop-goal redraw in stage 2, the goal term.
    for config in [&small, &tiny] {
        assert!(config.span_nav.action_head.stop);
        assert!(config.stage1.stop_goal_redraw == 0.0 && config.stage2.stop_goal_redraw > 0.0);
        assert!(config.vlm_pretrain.loss.goal > 0.0);
    }
    let (w, t) = (&mut small.vlm_pretrain, &tiny.vlm_pretrain);
    assert!(w.steps > t.steps);
    (w.steps, w.batch_size, w.qa_batch_size, w.grounding_batch_size, w.checkpoint_every) =
        (t.steps, t.batch_size, t.qa_batch_size, t.grounding_batch_size, t.checkpoint_every);
    for (small, tiny) in [(&mut small.stage1, &tiny.stage1), (&mut small.stage2, &tiny.stage2)] {
        small.steps = tiny.steps;
        small.batch_size = tiny.batch_size;
        small.qa_batch_size = tiny.qa_batch_size;
        small.checkpoint_every = tiny.checkpoint_every;
    }
    assert_eq!(small, tiny);
}
