//! One pretraining step of the default VQ-VAE (16 × 120 × 80 grid, f = 4) at batch 8 on the CPU
//! (flex). Issue 5 compares it with the identical architecture in PyTorch.

use std::hint::black_box;

use burn::prelude::*;
use burn::tensor::Distribution;
use criterion::{Criterion, criterion_group, criterion_main};
use occ_vqvae::model::VqVaeConfig;
use occ_vqvae::pretrain::{LossWeights, Pretrainer};

fn train_step(c: &mut Criterion) {
    let device = Device::flex().autodiff();
    device.seed(0);
    let mut trainer = Pretrainer::adamw(VqVaeConfig::new().init(&device), LossWeights::new(), 0.01);
    let x = Tensor::<4>::random([8, 16, 120, 80], Distribution::Bernoulli(0.1), &Device::flex());
    let mut group = c.benchmark_group("vqvae");
    group.sample_size(10);
    group.bench_function("train_step_batch8_flex", |b| b.iter(|| black_box(trainer.step(x.clone(), 1e-3))));
    group.finish();
}

criterion_group!(benches, train_step);
criterion_main!(benches);
