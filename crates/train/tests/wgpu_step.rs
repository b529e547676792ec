//! The GPU path kept honest: one VQ-VAE training step (forward, backward, global-norm clipping,
//! AdamW) on wgpu equals the same step on flex within 1e-4. On a machine without a GPU, wgpu
//! runs on Mesa's software Vulkan (lavapipe); the first step compiles kernels for minutes.
//!
//! `cargo test -p train --features wgpu --release --test wgpu_step` (`.ci/run` runs it).
#![cfg(feature = "wgpu")]

use burn::module::Module;
use burn::prelude::*;
use burn::tensor::Distribution;
use model::backend::BackendKind;
use occ_vqvae::model::VqVaeConfig;
use occ_vqvae::pretrain::{LossWeights, Pretrainer, StepLosses};
use train::clip::clip_global_norm;

fn config() -> VqVaeConfig {
    VqVaeConfig {
        height_slices: 4,
        grid: [24, 16],
        channels: 8,
        channel_mult: vec![1, 2],
        latent_dim: 8,
        codes: 16,
        ..VqVaeConfig::default()
    }
}

fn host<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().convert::<f32>().try_to_vec::<f32>().unwrap()
}

/// One clipped step on `device` from the weights in `record`; the losses and the updated stem,
/// output and codebook weights.
fn step_on(device: &Device, weights: &std::path::Path, occupancy: &[f32]) -> (StepLosses, Vec<Vec<f32>>) {
    let train = device.clone().autodiff();
    let model = config().init(&train).try_load_file(weights).unwrap();
    let mut pretrainer = Pretrainer::adamw(model, LossWeights::default(), 0.01);
    let x = Tensor::<4>::from_data(TensorData::new(occupancy.to_vec(), [2, 4, 24, 16]), &train);
    let mut out = pretrainer.gradients(x);
    clip_global_norm(&pretrainer.model, &mut out.grads, 1.0);
    pretrainer.apply(out.grads, 1e-3);
    let m = &pretrainer.model;
    let params =
        vec![host(m.encoder.stem_weight()), host(m.decoder.out_weight()), host(m.quantizer.codebook.val())];
    (out.losses, params)
}

#[test]
fn a_training_step_on_wgpu_matches_flex() {
    let flex = Device::flex();
    flex.seed(11);
    let tmp = tempfile::tempdir().unwrap();
    let weights = tmp.path().join("init");
    config().init(&flex).materialize().save_file(&weights).unwrap();
    let weights = weights.with_extension("bpk");
    let occupancy = host(Tensor::<4>::random([2, 4, 24, 16], Distribution::Bernoulli(0.3), &flex));

    let (flex_losses, flex_params) = step_on(&flex, &weights, &occupancy);
    let wgpu = BackendKind::Wgpu.device().unwrap();
    let (wgpu_losses, wgpu_params) = step_on(&wgpu, &weights, &occupancy);
    println!("flex {flex_losses:?}\nwgpu {wgpu_losses:?}");
    for (a, b) in [
        (flex_losses.loss, wgpu_losses.loss),
        (flex_losses.bce, wgpu_losses.bce),
        (flex_losses.lovasz, wgpu_losses.lovasz),
        (flex_losses.vq, wgpu_losses.vq),
    ] {
        assert!((a - b).abs() <= 1e-4, "losses: flex {a} vs wgpu {b}");
    }
    for (name, (a, b)) in ["stem", "out", "codebook"].iter().zip(flex_params.iter().zip(&wgpu_params)) {
        let worst = a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0f32, f32::max);
        assert!(worst <= 1e-4, "{name} weights after the step differ by {worst}");
    }
}
