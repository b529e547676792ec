//! Group normalisation with the affine folded into one per-channel scale and shift.
//!
//! burn's `GroupNorm` normalises (`(x − μ) / σ`) and then applies `γ` and `β`, five passes over
//! the activation forwards and about twice that backwards. Here `γ / σ` and `β − μ·γ / σ` are
//! computed per sample and channel first (`[B, C, 1]`, tiny), so the activation is touched by the
//! statistics (`x²`) and one multiply-add. Parameters are `GroupNorm`'s (`gamma`, `beta`, `[C]`)
//! under the same names. [`Norm::forward_silu`], the pair every ResNet block applies, runs the
//! project's fused kernel on the CPU backends, `flex` and `ndarray`
//! ([`norm_kernel`](crate::norm_kernel)).

use burn::module::Param;
use burn::nn::GroupNormConfig;
use burn::prelude::*;
use burn::tensor::activation;

use crate::cpu_kernels;

/// `G` groups over `C` channels; `ε` inside the square root.
#[derive(Config, Debug)]
pub struct NormConfig {
    pub groups: usize,
    pub channels: usize,
    #[config(default = 1e-5)]
    pub epsilon: f64,
}

/// See [`NormConfig`]; `[B, C, H, W]` → `[B, C, H, W]`.
#[derive(Module, Debug)]
pub struct Norm {
    /// `γ`, `[C]`.
    pub gamma: Param<Tensor<1>>,
    /// `β`, `[C]`.
    pub beta: Param<Tensor<1>>,
    groups: usize,
    epsilon: f64,
}

impl NormConfig {
    /// `γ = 1`, `β = 0`, as `GroupNorm`.
    pub fn init(&self, device: &Device) -> Norm {
        assert!(
            self.groups > 0 && self.channels.is_multiple_of(self.groups),
            "{} channels do not split into {} groups",
            self.channels,
            self.groups
        );
        let reference = GroupNormConfig::new(self.groups, self.channels).init(device);
        let (Some(gamma), Some(beta)) = (reference.gamma, reference.beta) else {
            unreachable!("GroupNorm is affine by default")
        };
        Norm { gamma, beta, groups: self.groups, epsilon: self.epsilon }
    }
}

impl Norm {
    /// `γ·(x − μ)/σ + β`, `μ` and `σ² + ε` over each sample's group of `C / G` channels.
    /// `[B, C, H, W]` → `[B, C, H, W]`.
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let [b, c, h, w] = x.dims();
        let g = self.groups;
        let grouped = x.clone().reshape([b, g, c / g * h * w]);
        let mean = grouped.clone().mean_dim(2);
        // E[x²] − E[x]²: one pass fewer than centring first; exact enough for activations whose
        // mean is not orders of magnitude above their spread.
        let var = (grouped.square().mean_dim(2) - mean.clone().square()).clamp_min(0.0);
        let inv_std = var.add_scalar(self.epsilon).sqrt().recip();
        // Per group `[B, G, 1]` → per channel `[B, C, 1]`.
        let per_channel = |t: Tensor<3>| t.expand([b, g, c / g]).reshape([b, c, 1]);
        let scale = per_channel(inv_std) * self.gamma.val().reshape([1, c, 1]);
        let shift = self.beta.val().reshape([1, c, 1]) - per_channel(mean) * scale.clone();
        (x.reshape([b, c, h * w]) * scale + shift).reshape([b, c, h, w])
    }

    /// `silu(self.forward(x))`, `[B, C, H, W]` → `[B, C, H, W]`: the project's fused kernel on
    /// `flex` and `ndarray` in `f32`, burn's operations elsewhere (wgpu).
    pub fn forward_silu(&self, x: Tensor<4>) -> Tensor<4> {
        let (gamma, beta) = (self.gamma.val(), self.beta.val());
        cpu_kernels::norm_silu(x, gamma, beta, self.groups, self.epsilon, |x| {
            activation::silu(self.forward(x))
        })
    }
}
