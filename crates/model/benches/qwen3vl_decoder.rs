//! Text-decoder forward throughput at Qwen3-VL-2B's layer shape (hidden 2048, 16 query / 8 kv
//! heads of 128, SwiGLU 6144, interleaved MRoPE) with 2 layers, on each backend compiled in:
//! a 256-token prefill (tokens/s = 256 / time) and one KV-cached decoding step after it.
//! The vocabulary is cut to 1024: the embedding lookup is not the decoder's cost.
//!
//! `python3 scripts/decoder_reference.py --what prefill|decode` times the same in PyTorch;
//! `cargo xtask bench -- qwen3vl_decoder` runs both and prints the ratios.

use std::hint::black_box;

use burn::prelude::*;
use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use model::backend::BackendKind;
use model::qwen3vl::position::continuation;
use model::qwen3vl::text::TextModel;
use model::qwen3vl::{KvCache, TextConfig};

fn config() -> TextConfig {
    TextConfig {
        vocab_size: 1024,
        hidden_size: 2048,
        intermediate_size: 6144,
        num_hidden_layers: 2,
        num_attention_heads: 16,
        num_key_value_heads: 8,
        head_dim: 128,
        rms_norm_eps: 1e-6,
        attention_bias: false,
        rope_theta: 5_000_000.0,
        mrope_section: [24, 20, 20],
        mrope_interleaved: true,
    }
}

fn decoder(c: &mut Criterion) {
    model::occ_vqvae::allocator::keep_freed_memory();
    let seq = 256;
    let mut group = c.benchmark_group("qwen3vl_decoder_2b_2layers");
    group.sample_size(10);
    for backend in BackendKind::ALL {
        let Ok(device) = backend.device() else { continue };
        let model = TextModel::new(&config(), &device);
        let embeds =
            Tensor::<3>::random([1, seq, 2048], burn::tensor::Distribution::Normal(0.0, 1.0), &device);
        let positions = continuation(0, seq, &[0]);
        group.throughput(Throughput::Elements(seq as u64));
        group.bench_function(format!("prefill_{seq}_{backend}"), |b| {
            b.iter(|| {
                let out = model.forward(embeds.clone(), &positions, None, None, None);
                black_box(out.into_data())
            })
        });
        let mut cache = KvCache::new();
        let _ = model.forward(embeds.clone(), &positions, Some(&mut cache), None, None).into_data();
        let step = embeds.clone().narrow(1, 0, 1);
        let step_positions = continuation(seq, 1, &[0]);
        group.throughput(Throughput::Elements(1));
        group.bench_function(format!("decode_step_after_{seq}_{backend}"), |b| {
            b.iter(|| {
                let mut c = cache.clone();
                black_box(model.forward(step.clone(), &step_positions, Some(&mut c), None, None).into_data())
            })
        });
    }
    group.finish();
}

criterion_group!(benches, decoder);
criterion_main!(benches);
