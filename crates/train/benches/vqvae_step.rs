//! One `train vqvae` step of the default VQ-VAE (16 × 120 × 80 grid, f = 4, 512 codes) at batch 8
//! on each CPU backend compiled in: forward, BCE + Lovász + VQ, backward, global-norm clipping,
//! AdamW. `python3 scripts/vqvae_reference.py bench` times the identical step in PyTorch.

use std::hint::black_box;

use burn::prelude::*;
use burn::tensor::Distribution;
use criterion::{Criterion, criterion_group, criterion_main};
use model::backend::BackendKind;
use occ_vqvae::model::VqVaeConfig;
use occ_vqvae::pretrain::{LossWeights, Pretrainer};
use train::clip::clip_global_norm;

fn train_step(c: &mut Criterion) {
    occ_vqvae::allocator::keep_freed_memory();
    let mut group = c.benchmark_group("vqvae");
    group.sample_size(10);
    for backend in [BackendKind::Flex, BackendKind::Ndarray] {
        let Ok(inference) = backend.device() else { continue };
        let device = inference.clone().autodiff();
        device.seed(0);
        let mut trainer =
            Pretrainer::adamw(VqVaeConfig::default().init(&device), LossWeights::default(), 0.01);
        let x = Tensor::<4>::random([8, 16, 120, 80], Distribution::Bernoulli(0.1), &device);
        group.bench_function(format!("train_step_batch8_{backend}"), |b| {
            b.iter(|| {
                let mut out = trainer.gradients(x.clone());
                let norm = clip_global_norm(&trainer.model, &mut out.grads, 1.0);
                trainer.apply(out.grads, 1e-3);
                black_box((out.losses, norm))
            })
        });
    }
    group.finish();
}

criterion_group!(benches, train_step);
criterion_main!(benches);
