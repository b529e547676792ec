//! The burn port against transformers (`scripts/make_qwen3vl_fixtures.py`): logits of text-only
//! and image + text inputs to 1e-4 on three small random models (GQA ratios 1, 2 and 4; tied and
//! untied heads; one or two DeepStack levels; different mrope sections; f32, bf16 and sharded f16
//! checkpoints), the same 3D position ids, the same greedy tokens, and KV-cached decoding equal to
//! a full forward.

use std::path::PathBuf;

use burn::prelude::*;
use model::qwen3vl::model::{GenerateOptions, Sampling};
use model::qwen3vl::position::{VisualTokens, rope_index};
use model::qwen3vl::{Checkpoint, KvCache, Qwen3Vl, Visual, load_model_dir};

mod common;

const MODELS: [&str; 3] = ["tied_gqa2", "untied_mha_bf16", "gqa4_f16_sharded"];

fn fixture(name: &str) -> PathBuf {
    common::repo().join("tests/fixtures/qwen3vl").join(name)
}

struct Case {
    model: Qwen3Vl,
    text_ids: Vec<u32>,
    image_ids: Vec<u32>,
    images: Visual,
    expected: Checkpoint,
}

fn ids(file: &Checkpoint) -> Vec<u32> {
    file.read_i64("input_ids").unwrap().into_iter().map(|i| i as u32).collect()
}

fn case(name: &str) -> Case {
    let device = Device::flex();
    let dir = fixture(name);
    let model = load_model_dir(&dir, &device).unwrap_or_else(|e| panic!("{e}"));
    let text = Checkpoint::open_file(&dir.join("inputs_text.safetensors")).unwrap();
    let image = Checkpoint::open_file(&dir.join("inputs_image.safetensors")).unwrap();
    let pixel_shape = image.shape("pixel_values").unwrap().to_vec();
    let pixels = image.read_f32("pixel_values").unwrap();
    let grids = image
        .read_i64("image_grid_thw")
        .unwrap()
        .chunks(3)
        .map(|g| [g[0] as usize, g[1] as usize, g[2] as usize])
        .collect();
    Case {
        model,
        text_ids: ids(&text),
        image_ids: ids(&image),
        images: Visual {
            pixel_values: Tensor::from_data(TensorData::new(pixels, pixel_shape), &device),
            grids,
        },
        expected: Checkpoint::open_file(&dir.join("expected.safetensors")).unwrap(),
    }
}

fn host(t: Tensor<3>) -> Vec<f32> {
    t.into_data().convert::<f32>().try_to_vec::<f32>().unwrap()
}

fn max_abs(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max)
}

#[test]
fn logits_match_transformers_text_only_and_with_images() {
    for name in MODELS {
        let c = case(name);
        let text = host(c.model.forward(std::slice::from_ref(&c.text_ids), None, None).unwrap());
        let err = max_abs(&text, &c.expected.read_f32("logits_text").unwrap());
        assert!(err <= 1e-4, "{name}: text-only logits differ by {err}");
        let image = host(c.model.forward(std::slice::from_ref(&c.image_ids), Some(&c.images), None).unwrap());
        let err = max_abs(&image, &c.expected.read_f32("logits_image").unwrap());
        assert!(err <= 1e-4, "{name}: image + text logits differ by {err}");
    }
}

#[test]
fn position_ids_match_get_rope_index() {
    for name in MODELS {
        let c = case(name);
        let cfg = &c.model.config;
        let tokens = VisualTokens {
            image_token_id: cfg.image_token_id,
            video_token_id: cfg.video_token_id,
            spatial_merge_size: cfg.vision.spatial_merge_size,
        };
        let r = rope_index(std::slice::from_ref(&c.image_ids), &c.images.grids, &[], tokens).unwrap();
        let flat: Vec<i64> = r.positions.iter().flatten().flatten().copied().collect();
        assert_eq!(flat, c.expected.read_i64("position_ids_image").unwrap(), "{name}");
    }
}

#[test]
fn greedy_generation_gives_transformers_tokens() {
    for name in MODELS {
        let c = case(name);
        let options = GenerateOptions { max_new_tokens: 8, stop_tokens: vec![], sampling: Sampling::Greedy };
        let got = c.model.generate(&c.text_ids, None, None, &options).unwrap();
        let want: Vec<u32> =
            c.expected.read_i64("generated_text").unwrap().into_iter().map(|i| i as u32).collect();
        assert_eq!(got, want, "{name}");
    }
}

#[test]
fn kv_cached_decoding_equals_a_full_forward() {
    let c = case("tied_gqa2");
    let text = &c.model.model.language_model;
    let full_ids = c.image_ids.clone();
    let split = full_ids.len() - 4;
    let full = host(c.model.forward(std::slice::from_ref(&full_ids), Some(&c.images), None).unwrap());
    // The image prompt through the cache, then the last four tokens one at a time.
    let p = c.model.prepare(&[full_ids[..split].to_vec()], Some(&c.images), None).unwrap();
    let mut cache = KvCache::new();
    let mut steps = host(c.model.logits(text.forward(
        p.embeds,
        &p.rope.positions,
        Some(&mut cache),
        p.deepstack.as_ref(),
        None,
    )));
    let device = Device::flex();
    for &id in &full_ids[split..] {
        let embeds = text.embed(Tensor::from_data(TensorData::new(vec![i64::from(id)], [1, 1]), &device));
        let positions = model::qwen3vl::position::continuation(cache.len(), 1, &p.rope.deltas);
        steps.extend(host(c.model.logits(text.forward(embeds, &positions, Some(&mut cache), None, None))));
    }
    assert_eq!(cache.len(), full_ids.len());
    let err = max_abs(&steps, &full);
    assert!(err <= 1e-4, "cached decoding differs from the full forward by {err}");
}
