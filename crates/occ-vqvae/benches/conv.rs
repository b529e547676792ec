//! Forward and backward of one trained 3×3 convolution on flex: the VQ-VAE's `Conv` (the
//! project's kernel, `occ_vqvae::conv_kernel`) against burn's `conv2d`, at the default VQ-VAE's
//! shapes at batch 8 (`[C_in → C_out, H × W, stride]`) and at a SPAN-Nav batch's (4 rows, 16 → 16
//! at the tiny grid's 60 × 40). `python3 scripts/vqvae_reference.py conv-bench` times the same
//! convolutions in PyTorch.

use std::hint::black_box;

use burn::prelude::*;
use burn::tensor::Distribution;
use burn::tensor::module::conv2d;
use burn::tensor::ops::ConvOptions;
use criterion::{Criterion, criterion_group, criterion_main};
use occ_vqvae::conv::ConvConfig;

/// `(batch, C_in, C_out, [H, W], stride)`.
const CASES: [(usize, usize, usize, [usize; 2], usize); 5] = [
    (8, 32, 32, [120, 80], 1),
    (8, 16, 32, [120, 80], 1),
    (8, 64, 64, [60, 40], 1),
    (8, 32, 32, [120, 80], 2),
    (4, 16, 16, [60, 40], 1),
];

fn forward_backward(c: &mut Criterion) {
    occ_vqvae::allocator::keep_freed_memory();
    let mut group = c.benchmark_group("conv3x3");
    group.sample_size(10);
    let device = Device::flex().autodiff();
    device.seed(0);
    for (batch, c_in, c_out, [h, w], s) in CASES {
        let conv = ConvConfig::new([c_in, c_out], 3).with_stride(s).with_padding(1).init(&device);
        let x =
            Tensor::<4>::random([batch, c_in, h, w], Distribution::Normal(0.0, 1.0), &device).require_grad();
        let step = |y: Tensor<4>| {
            let grads = y.powi_scalar(2).sum().backward();
            black_box((conv.weight.grad(&grads), x.grad(&grads)))
        };
        let name = format!("b{batch}_{c_in}to{c_out}_{h}x{w}_s{s}");
        group.bench_function(format!("conv_{name}"), |b| b.iter(|| step(conv.forward(x.clone()))));
        let options = ConvOptions::new([s, s], [1, 1], [1, 1], 1);
        let bias = conv.bias.as_ref().map(|b| b.val());
        group.bench_function(format!("burn_conv2d_{name}"), |b| {
            b.iter(|| step(conv2d(x.clone(), conv.weight.val(), bias.clone(), options.clone())))
        });
    }
    group.finish();
}

criterion_group!(benches, forward_backward);
criterion_main!(benches);
