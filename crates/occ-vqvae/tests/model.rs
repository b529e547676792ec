//! The VQ-VAE's shapes (even and odd grids) and that one backward pass reaches every part.

use burn::prelude::*;
use burn::tensor::Distribution;
use occ_vqvae::loss::{bce_with_logits, lovasz_hinge};
use occ_vqvae::model::VqVaeConfig;

#[test]
fn shapes_follow_the_grid_and_the_downsampling_factor() {
    let device = Device::flex();
    let model = VqVaeConfig::default().init(&device);
    let x = Tensor::<4>::random([2, 16, 120, 80], Distribution::Bernoulli(0.2), &device);
    let z = model.encode(x);
    assert_eq!(z.dims(), [2, 64, 30, 20], "f = 4: 120 × 80 → 30 × 20");
    let q = model.quantize(z.clone());
    assert_eq!(q.z_q.dims(), z.dims());
    assert_eq!(q.indices.dims(), [2, 30, 20]);
    assert_eq!(model.decode(q.z_q).dims(), [2, 16, 120, 80]);
    // Odd sizes come back exactly.
    let odd =
        VqVaeConfig { grid: [15, 9], height_slices: 4, channels: 8, latent_dim: 8, ..VqVaeConfig::default() };
    assert_eq!(odd.sizes(), vec![[15, 9], [8, 5], [4, 3]]);
    let model = odd.init(&device);
    let x = Tensor::<4>::random([1, 4, 15, 9], Distribution::Bernoulli(0.5), &device);
    assert_eq!(model.decode(model.encode(x)).dims(), [1, 4, 15, 9]);
}

#[test]
fn one_backward_pass_reaches_encoder_codebook_and_decoder() {
    let device = Device::flex().autodiff();
    let config = VqVaeConfig {
        grid: [24, 16],
        height_slices: 4,
        channels: 8,
        latent_dim: 8,
        codes: 32,
        ..VqVaeConfig::default()
    };
    let model = config.init(&device);
    let x = Tensor::<4>::random([2, 4, 24, 16], Distribution::Bernoulli(0.3), &device);
    let q = model.quantize(model.encode(x.clone()));
    let logits = model.decode(q.z_q.clone());
    let loss = bce_with_logits(logits.clone(), x.clone()) + lovasz_hinge(logits, x, true) + q.loss;
    let grads = loss.backward();
    let nonzero = |g: Option<Tensor<2>>| g.is_some_and(|g| g.abs().sum().into_scalar::<f32>() > 0.0);
    assert!(nonzero(model.quantizer.codebook.val().grad(&grads)), "codebook");
    let stem = model.encoder.stem_weight();
    assert!(
        stem.grad(&grads).is_some_and(|g| g.abs().sum().into_scalar::<f32>() > 0.0),
        "encoder, through the straight-through estimator"
    );
    let out = model.decoder.out_weight();
    assert!(out.grad(&grads).is_some_and(|g| g.abs().sum().into_scalar::<f32>() > 0.0), "decoder");
}
