//! The VQ-VAE overfits a small fixed set of occupancy grids: IoU ≥ 0.9 well within a minute on
//! the CPU, with every loss term falling.

use burn::prelude::*;
use occ_vqvae::model::VqVaeConfig;
use occ_vqvae::pretrain::{Evaluation, LossWeights, Pretrainer};

/// Four 4 × 24 × 16 grids: walls, boxes and a table-like slab, different in each.
fn samples(device: &Device) -> Tensor<4> {
    let (b, z, x, y) = (4, 4, 24, 16);
    let mut v = vec![0.0f32; b * z * x * y];
    let mut set =
        |bi: usize, zs: std::ops::Range<usize>, xs: std::ops::Range<usize>, ys: std::ops::Range<usize>| {
            for zi in zs {
                for xi in xs.clone() {
                    for yi in ys.clone() {
                        v[((bi * z + zi) * x + xi) * y + yi] = 1.0;
                    }
                }
            }
        };
    for bi in 0..b {
        set(bi, 0..4, 0..24, 0..2); // a wall on the right
        set(bi, 0..2, 4 + 3 * bi..9 + 3 * bi, 6..10); // a box moving forward
        set(bi, 3..4, 14..20, 3 + bi..12); // a slab at the top slice
    }
    Tensor::from_data(TensorData::new(v, [b, z, x, y]), device)
}

#[test]
fn overfits_a_small_set() {
    let device = Device::flex().autodiff();
    device.seed(1);
    let config = VqVaeConfig {
        grid: [24, 16],
        height_slices: 4,
        channels: 16,
        latent_dim: 16,
        codes: 64,
        ..VqVaeConfig::default()
    };
    let mut trainer = Pretrainer::adamw(config.init(&device), LossWeights::default(), 1e-4);
    let plain = Device::flex();
    let x = samples(&plain);
    let first = trainer.step(x.clone(), 2e-3);
    let mut last = first;
    for _ in 0..100 {
        last = trainer.step(x.clone(), 2e-3);
    }
    let mut evaluation = Evaluation::default();
    evaluation.add(&trainer.model.valid(), &trainer.weights, x);
    let (continuous, quantized) = (evaluation.continuous, evaluation.quantized);
    println!(
        "first {first:?}\nlast {last:?}\nIoU continuous {:.3}, quantized {:.3}",
        continuous.iou(),
        quantized.iou()
    );
    assert!(continuous.iou() >= 0.9, "continuous IoU {}", continuous.iou());
    assert!(last.bce < first.bce / 4.0 && last.lovasz < first.lovasz / 2.0, "{first:?} → {last:?}");
    assert!(continuous.free_iou() > 0.9);
}
