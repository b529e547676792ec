//! One pretraining step of the VQ-VAE and its evaluation, independent of where batches come
//! from: `L = λ_c·BCE + λ_l·Lovász + λ_vq·L_vq` on the decoded quantized latents, AdamW with a
//! per-step learning rate.

use burn::optim::{AdamWConfig, GradientsParams, ModuleOptimizer};
use burn::prelude::*;
use serde::{Deserialize, Serialize};
use span_config::{Invalid, Validate, require_finite};

use crate::loss::{bce_with_logits, lovasz_hinge};
use crate::model::OccVqVae;

/// Loss weights `λ_c, λ_l, λ_vq` (OccWorld's analogue is 10 / 1 / 1); a `[vqvae.loss]` table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LossWeights {
    pub bce: f64,
    pub lovasz: f64,
    pub vq: f64,
}

impl Default for LossWeights {
    fn default() -> Self {
        Self { bce: 10.0, lovasz: 1.0, vq: 1.0 }
    }
}

impl Validate for LossWeights {
    fn validate(&self) -> Result<(), Invalid> {
        for (key, w) in [("bce", self.bce), ("lovasz", self.lovasz), ("vq", self.vq)] {
            require_finite(key, w)?;
            if w < 0.0 {
                return Err(Invalid::new(key, format!("expected a weight >= 0, got {w}")));
            }
        }
        Ok(())
    }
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

/// What one forward and backward pass gives before the optimizer runs.
pub struct StepGradients {
    pub losses: StepLosses,
    pub grads: GradientsParams,
    /// How many latent cells chose each code, `[K]`.
    pub code_counts: Vec<u64>,
}

impl Pretrainer {
    /// AdamW (weight decay `weight_decay`) over `model`, which must live on an autodiff device.
    pub fn adamw(model: OccVqVae, weights: LossWeights, weight_decay: f64) -> Self {
        let optimizer = AdamWConfig::new().with_weight_decay(weight_decay as f32).init();
        Self { model, optimizer, weights }
    }

    /// Losses, gradients and code usage of occupancy `[B, Z, X, Y]` (0/1), model unchanged.
    pub fn gradients(&self, occupancy: Tensor<4>) -> StepGradients {
        let z = self.model.encode(occupancy.clone());
        let pass = quantized_pass(&self.model, &self.weights, z, occupancy);
        let grads = GradientsParams::from_grads(pass.loss.backward(), &self.model);
        StepGradients { losses: pass.losses, grads, code_counts: pass.code_counts }
    }

    /// One AdamW update with `grads` at learning rate `lr`.
    pub fn apply(&mut self, grads: GradientsParams, lr: f64) {
        self.model = self.optimizer.step(lr, self.model.clone(), grads);
    }

    /// One optimisation step on occupancy `[B, Z, X, Y]` (0/1) at learning rate `lr`, unclipped.
    pub fn step(&mut self, occupancy: Tensor<4>, lr: f64) -> StepLosses {
        let StepGradients { losses, grads, .. } = self.gradients(occupancy);
        self.apply(grads, lr);
        losses
    }
}

/// The quantized path of a batch: `z` → codebook → decoder, and the weighted loss against
/// `occupancy`.
struct QuantizedPass {
    /// `λ_c·BCE + λ_l·Lovász + λ_vq·L_vq`, `[1]`, differentiable.
    loss: Tensor<1>,
    losses: StepLosses,
    /// Occupancy logits of the decoded quantized latent.
    logits: Tensor<4>,
    code_counts: Vec<u64>,
}

fn quantized_pass(
    model: &OccVqVae,
    weights: &LossWeights,
    z: Tensor<4>,
    occupancy: Tensor<4>,
) -> QuantizedPass {
    let q = model.quantize(z);
    let code_counts = model.quantizer.usage(q.indices.clone());
    let logits = model.decode(q.z_q);
    let bce = bce_with_logits(logits.clone(), occupancy.clone());
    let lovasz = lovasz_hinge(logits.clone(), occupancy, true);
    let loss = bce.clone().mul_scalar(weights.bce)
        + lovasz.clone().mul_scalar(weights.lovasz)
        + q.loss.clone().mul_scalar(weights.vq);
    let losses = StepLosses {
        loss: loss.clone().into_scalar::<f32>(),
        bce: bce.into_scalar::<f32>(),
        lovasz: lovasz.into_scalar::<f32>(),
        vq: q.loss.into_scalar::<f32>(),
    };
    QuantizedPass { loss, losses, logits, code_counts }
}

/// Validation over a split, accumulated batch by batch: IoU of the decoded continuous and
/// quantized latents, the training loss (on the quantized path), and code usage.
#[derive(Debug, Clone, Default)]
pub struct Evaluation {
    pub continuous: IouCounts,
    pub quantized: IouCounts,
    /// Latent cells per code, `[K]` (empty before the first batch).
    pub code_counts: Vec<u64>,
    loss_sums: [f64; 4],
    samples: usize,
}

impl Evaluation {
    /// Adds occupancy `[B, Z, X, Y]` (0/1) run through `model` (use `model.valid()`).
    pub fn add(&mut self, model: &OccVqVae, weights: &LossWeights, occupancy: Tensor<4>) {
        let batch = occupancy.dims()[0];
        let z = model.encode(occupancy.clone());
        self.continuous.add(model.decode(z.clone()), occupancy.clone());
        let pass = quantized_pass(model, weights, z, occupancy.clone());
        if self.code_counts.is_empty() {
            self.code_counts = pass.code_counts;
        } else {
            self.code_counts.iter_mut().zip(pass.code_counts).for_each(|(total, k)| *total += k);
        }
        self.quantized.add(pass.logits, occupancy);
        let [bce, lovasz, vq] = [pass.losses.bce, pass.losses.lovasz, pass.losses.vq].map(f64::from);
        let loss = weights.bce * bce + weights.lovasz * lovasz + weights.vq * vq;
        for (sum, term) in self.loss_sums.iter_mut().zip([loss, bce, lovasz, vq]) {
            *sum += term * batch as f64;
        }
        self.samples += batch;
    }

    /// Sample-weighted mean of each loss term.
    pub fn mean_losses(&self) -> StepLosses {
        let n = self.samples.max(1) as f64;
        let [loss, bce, lovasz, vq] = self.loss_sums.map(|s| (s / n) as f32);
        StepLosses { loss, bce, lovasz, vq }
    }

    /// `exp(H)` of the code distribution (1 = one code, `K` = all codes equally).
    pub fn codebook_perplexity(&self) -> f64 {
        let total: u64 = self.code_counts.iter().sum();
        if total == 0 {
            return 0.0;
        }
        let entropy: f64 = self
            .code_counts
            .iter()
            .filter(|&&k| k > 0)
            .map(|&k| {
                let p = k as f64 / total as f64;
                -p * p.ln()
            })
            .sum();
        entropy.exp()
    }

    /// Fraction of codes chosen at least once.
    pub fn codebook_usage(&self) -> f64 {
        if self.code_counts.is_empty() {
            return 0.0;
        }
        self.code_counts.iter().filter(|&&k| k > 0).count() as f64 / self.code_counts.len() as f64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn perplexity_and_usage_of_known_distributions() {
        let with = |counts: Vec<u64>| Evaluation { code_counts: counts, ..Evaluation::default() };
        let two_equal = with(vec![3, 3, 0, 0]);
        assert!((two_equal.codebook_perplexity() - 2.0).abs() < 1e-12);
        assert_eq!(two_equal.codebook_usage(), 0.5);
        let one = with(vec![0, 9, 0, 0]);
        assert!((one.codebook_perplexity() - 1.0).abs() < 1e-12);
        // Brute force: p = (1/4, 3/4).
        let skewed = with(vec![1, 3]);
        let h = -(0.25f64 * 0.25f64.ln() + 0.75 * 0.75f64.ln());
        assert!((skewed.codebook_perplexity() - h.exp()).abs() < 1e-12);
        assert_eq!(Evaluation::default().codebook_usage(), 0.0);
    }
}
