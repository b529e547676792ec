//! Forward and backward of one trained 3×3 convolution on flex at the shapes of a SPAN-Nav batch
//! (4 rows, 16 → 16 channels at the tiny grid's 60 × 40 and the default 120 × 80): the VQ-VAE's
//! `Conv` (the batch padded to 5 rows, see `occ_vqvae::conv`) against burn's `conv2d` on the
//! batch as it is.

use std::hint::black_box;

use burn::prelude::*;
use burn::tensor::Distribution;
use burn::tensor::module::conv2d;
use burn::tensor::ops::ConvOptions;
use criterion::{Criterion, criterion_group, criterion_main};
use occ_vqvae::conv::ConvConfig;

fn forward_backward(c: &mut Criterion) {
    let mut group = c.benchmark_group("conv3x3_batch4_16to16");
    group.sample_size(10);
    let device = Device::flex().autodiff();
    device.seed(0);
    let conv = ConvConfig::new([16, 16], 3).with_padding(1).init(&device);
    for [h, w] in [[60, 40], [120, 80]] {
        let x = Tensor::<4>::random([4, 16, h, w], Distribution::Normal(0.0, 1.0), &device).require_grad();
        let step = |y: Tensor<4>| {
            let grads = y.powi_scalar(2).sum().backward();
            black_box((conv.weight.grad(&grads), x.grad(&grads)))
        };
        group.bench_function(format!("conv_{h}x{w}"), |b| b.iter(|| step(conv.forward(x.clone()))));
        let options = ConvOptions::new([1, 1], [1, 1], [1, 1], 1);
        let bias = conv.bias.as_ref().map(|b| b.val());
        group.bench_function(format!("burn_conv2d_{h}x{w}"), |b| {
            b.iter(|| step(conv2d(x.clone(), conv.weight.val(), bias.clone(), options.clone())))
        });
    }
    group.finish();
}

criterion_group!(benches, forward_backward);
criterion_main!(benches);
