//! One pretraining step of the VQ-VAE and its evaluation, independent of where batches come
//! from: `L = λ_c·BCE + λ_l·Lovász + λ_vq·L_vq` on the decoded quantized latents, AdamW with a
//! per-step learning rate.

use burn::optim::{AdamWConfig, GradientsParams, ModuleOptimizer};
use burn::prelude::*;

use crate::loss::{bce_with_logits, lovasz_hinge};
use crate::model::OccVqVae;

/// Loss weights (OccWorld's analogue is 10 / 1 / 1).
#[derive(Config, Debug)]
pub struct LossWeights {
    #[config(default = 10.0)]
    pub bce: f64,
    #[config(default = 1.0)]
    pub lovasz: f64,
    #[config(default = 1.0)]
    pub vq: f64,
}

/// Every term of one step's loss, on the host.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepLosses {
    pub loss: f32,
    pub bce: f32,
    pub lovasz: f32,
    pub vq: f32,
}

/// Occupied-class counts for IoU, accumulated over a split.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct IouCounts {
    pub intersection: f64,
    pub union: f64,
    /// The same for the free class.
    pub free_intersection: f64,
    pub free_union: f64,
}

impl IouCounts {
    pub fn iou(&self) -> f64 {
        if self.union == 0.0 { 1.0 } else { self.intersection / self.union }
    }

    pub fn free_iou(&self) -> f64 {
        if self.free_union == 0.0 { 1.0 } else { self.free_intersection / self.free_union }
    }

    /// Adds the counts of `logits` (> 0 = occupied) against 0/1 `targets`.
    pub fn add(&mut self, logits: Tensor<4>, targets: Tensor<4>) {
        let predicted = logits.greater_elem(0.0).float();
        let sum = |t: Tensor<4>| f64::from(t.sum().into_scalar::<f32>());
        let both = predicted.clone() * targets.clone();
        let either = predicted.clone() + targets.clone() - both.clone();
        self.intersection += sum(both.clone());
        self.union += sum(either.clone());
        let cells = predicted.dims().iter().product::<usize>() as f64;
        // Free = not occupied: |¬p ∧ ¬t| = N − |p ∨ t|, |¬p ∨ ¬t| = N − |p ∧ t|.
        let (both, either) = (sum(both), sum(either));
        self.free_intersection += cells - either;
        self.free_union += cells - both;
    }
}

/// The model, its optimizer and loss weights.
pub struct Pretrainer {
    pub model: OccVqVae,
    pub optimizer: ModuleOptimizer,
    pub weights: LossWeights,
}

impl Pretrainer {
    /// AdamW (weight decay `weight_decay`) over `model`, which must live on an autodiff device.
    pub fn adamw(model: OccVqVae, weights: LossWeights, weight_decay: f64) -> Self {
        let optimizer = AdamWConfig::new().with_weight_decay(weight_decay as f32).init();
        Self { model, optimizer, weights }
    }

    /// One optimisation step on occupancy `[B, Z, X, Y]` (0/1) at learning rate `lr`.
    pub fn step(&mut self, occupancy: Tensor<4>, lr: f64) -> StepLosses {
        let z = self.model.encode(occupancy.clone());
        let q = self.model.quantize(z);
        let logits = self.model.decode(q.z_q);
        let bce = bce_with_logits(logits.clone(), occupancy.clone());
        let lovasz = lovasz_hinge(logits, occupancy, true);
        let w = &self.weights;
        let loss = bce.clone().mul_scalar(w.bce)
            + lovasz.clone().mul_scalar(w.lovasz)
            + q.loss.clone().mul_scalar(w.vq);
        let losses = StepLosses {
            loss: loss.clone().into_scalar::<f32>(),
            bce: bce.into_scalar::<f32>(),
            lovasz: lovasz.into_scalar::<f32>(),
            vq: q.loss.into_scalar::<f32>(),
        };
        let grads = GradientsParams::from_grads(loss.backward(), &self.model);
        self.model = self.optimizer.step(lr, self.model.clone(), grads);
        losses
    }
}

/// IoU counts of `model` on `occupancy`, decoding the continuous latent and the quantized one.
pub fn evaluate(model: &OccVqVae, occupancy: Tensor<4>) -> (IouCounts, IouCounts) {
    let z = model.encode(occupancy.clone());
    let (mut continuous, mut quantized) = (IouCounts::default(), IouCounts::default());
    continuous.add(model.decode(z.clone()), occupancy.clone());
    quantized.add(model.decode(model.quantize(z).z_q), occupancy);
    (continuous, quantized)
}
