//! One AdamW step over a 2048 × 8192 parameter (16.8 M values, the size class of the 2B shape's
//! embedding rows and MLP matrices, where the optimizer is memory-bound): burn's `AdamW` against
//! the project's single-pass `FusedAdamW`, on flex.
//!
//! `cargo bench -p train --bench adamw`

use std::cell::RefCell;

use burn::module::{Module, Param};
use burn::optim::{AdamWConfig, GradientsParams};
use burn::prelude::*;
use burn::tensor::Distribution;
use criterion::{BatchSize, Criterion, criterion_group, criterion_main};
use train::adamw::FusedAdamW;

#[derive(Module, Debug)]
struct Weights {
    w: Param<Tensor<2>>,
}

const SHAPE: [usize; 2] = [2048, 8192];

fn step(c: &mut Criterion) {
    let device = Device::flex().autodiff();
    device.seed(1);
    let weights =
        Weights { w: Param::from_tensor(Tensor::random(SHAPE, Distribution::Normal(0.0, 1.0), &device)) };
    let target = Tensor::<2>::random(SHAPE, Distribution::Normal(0.0, 1.0), &device);
    let grads = |weights: &Weights| {
        let loss = (weights.w.val() - target.clone()).powi_scalar(2).mean();
        GradientsParams::from_grads(loss.backward(), weights)
    };
    let mut group = c.benchmark_group("adamw");
    group.sample_size(10);
    let optimizers = [
        ("burn_flex", AdamWConfig::new().with_weight_decay(0.01).init()),
        ("fused_flex", FusedAdamW::init(0.01)),
    ];
    for (name, mut optimizer) in optimizers {
        // The first step creates the moments; the timed steps are the steady ones after it.
        // Stepped by value, as the trainers do, so that each tensor is uniquely owned.
        let current = RefCell::new(Some(optimizer.step(1e-3, weights.clone(), grads(&weights))));
        group.bench_function(name, |b| {
            b.iter_batched(
                || grads(current.borrow().as_ref().expect("put back after each step")),
                |g| {
                    let stepped = optimizer.step(1e-3, current.take().expect("put back after each step"), g);
                    *current.borrow_mut() = Some(stepped);
                },
                BatchSize::PerIteration,
            )
        });
    }
    group.finish();
}

criterion_group!(benches, step);
criterion_main!(benches);
