//! Planning latency per step of a `PlannerSession` on flex (the CPU default), after a history
//! longer than the sampled `K = 8` frames: the current frame through the vision encoder, the
//! prefix with pooled history, the spatial query, `H2O` and the VQ-VAE decoder, and the
//! `[spatial input][action query]` continuation on the KV cache.
//!
//! Two shapes, each with `N = 1` and `N = 150` spatial tokens: the tiny model (the test-sized
//! VLM, 96 × 96 images, the tiny VQ-VAE) and a Qwen3-VL-2B-shaped model cut to 2 text and 2
//! vision layers (hidden 2048 / 16 heads / 8 kv heads; vision hidden 1024; 224 × 224 images;
//! the vocabulary cut to 1024, which planning never reads beyond the prompt).
//!
//! `python3 scripts/plan_reference.py --model tiny --tokens 1` times the same step in PyTorch;
//! `cargo xtask bench -- span_nav_plan` runs both and prints the ratios.

use std::hint::black_box;

use burn::prelude::*;
use criterion::{Criterion, criterion_group, criterion_main};
use model::occ_vqvae::model::VqVaeConfig;
use model::qwen3vl::{Qwen3VlConfig, Visual};
use model::span_nav::{PlannerSession, SpanNav, SpanNavConfig};

struct Shape {
    name: &'static str,
    vlm: serde_json::Value,
    /// Image side in pixels (a multiple of patch × merge).
    image: usize,
    patch: usize,
}

fn shapes() -> Vec<Shape> {
    let tokens = serde_json::json!({
        "image_token_id": 1000, "video_token_id": 1001, "vision_start_token_id": 1002,
        "vision_end_token_id": 1003, "tie_word_embeddings": true
    });
    let with = |text: serde_json::Value, vision: serde_json::Value| {
        let mut v = tokens.clone();
        v["text_config"] = text;
        v["vision_config"] = vision;
        v
    };
    vec![
        Shape {
            name: "tiny",
            vlm: with(
                serde_json::json!({"vocab_size": 1024, "hidden_size": 64, "intermediate_size": 128,
                    "num_hidden_layers": 2, "num_attention_heads": 4, "num_key_value_heads": 2, "head_dim": 16,
                    "rope_theta": 10000.0, "rope_scaling": {"mrope_section": [4, 2, 2], "mrope_interleaved": true}}),
                serde_json::json!({"depth": 2, "hidden_size": 32, "intermediate_size": 64, "num_heads": 2,
                    "patch_size": 8, "temporal_patch_size": 2, "spatial_merge_size": 2, "out_hidden_size": 64,
                    "num_position_embeddings": 144, "deepstack_visual_indexes": [0]}),
            ),
            image: 96,
            patch: 8,
        },
        Shape {
            name: "2b_2layers",
            vlm: with(
                serde_json::json!({"vocab_size": 1024, "hidden_size": 2048, "intermediate_size": 6144,
                    "num_hidden_layers": 2, "num_attention_heads": 16, "num_key_value_heads": 8, "head_dim": 128,
                    "rope_theta": 5000000.0,
                    "rope_scaling": {"mrope_section": [24, 20, 20], "mrope_interleaved": true}}),
                serde_json::json!({"depth": 2, "hidden_size": 1024, "intermediate_size": 4096, "num_heads": 16,
                    "patch_size": 16, "temporal_patch_size": 2, "spatial_merge_size": 2, "out_hidden_size": 2048,
                    "num_position_embeddings": 2304, "deepstack_visual_indexes": [0, 1]}),
            ),
            image: 224,
            patch: 16,
        },
    ]
}

/// One camera's preprocessed frame: `[patches, 3·2·P·P]` and its grid.
fn frame(side: usize, patch: usize, seed: usize, device: &Device) -> Visual {
    let g = side / patch;
    let len = 3 * 2 * patch * patch;
    let values: Vec<f32> = (0..g * g * len).map(|i| (((i + seed * 7919) as f32) * 0.013).sin()).collect();
    Visual {
        pixel_values: Tensor::from_data(TensorData::new(values, [g * g, len]), device),
        grids: vec![[1, g, g]],
    }
}

fn plan(c: &mut Criterion) {
    model::occ_vqvae::allocator::keep_freed_memory();
    let device = Device::flex();
    let vqvae = VqVaeConfig {
        channels: 16,
        channel_mult: vec![1, 2, 2],
        latent_dim: 32,
        codes: 128,
        ..VqVaeConfig::default()
    };
    let mut group = c.benchmark_group("span_nav_plan_step");
    group.sample_size(10);
    for shape in shapes() {
        let vlm = Qwen3VlConfig::from_json(&shape.vlm).expect("valid benchmark config");
        for n in [1, 150] {
            let config = SpanNavConfig { spatial_tokens: n, ..SpanNavConfig::default() };
            let model = SpanNav::new(&config, &vlm, &vqvae, &device);
            let prompt: Vec<u32> = (0..40).collect();
            let mut session = PlannerSession::new(&model, prompt, 0);
            let suffix = [41, 42];
            for k in 0..10 {
                session.step(&frame(shape.image, shape.patch, k, &device), &suffix).expect("plans");
            }
            let next = frame(shape.image, shape.patch, 99, &device);
            group.bench_function(format!("{}_n{n}_flex", shape.name), |b| {
                b.iter(|| black_box(session.step(&next, &suffix).expect("plans").trajectory))
            });
        }
    }
    group.finish();
}

criterion_group!(benches, plan);
criterion_main!(benches);
