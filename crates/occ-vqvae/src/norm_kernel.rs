//! A CPU kernel in `f32` for `silu(group_norm(x))`, the pair every ResNet block of the VQ-VAE
//! applies, forward and backward, each group in parallel: the statistics in one pass over the
//! group and the values in another (a third backwards for the group's sums). burn
//! composes the pair from about a dozen operations, each a pass over the activation (and a fresh
//! buffer) forwards and more backwards, one thread each: at the default VQ-VAE's shapes that was
//! a third of the training step (`cargo bench --bench vqvae_step`).
//!
//! `x [B, C, H·W]` contiguous; per sample and group of `C / G` channels `μ`, `σ² = E[x²] − μ²`
//! (clamped at 0, as [`Norm`](crate::norm::Norm) computes it) and `x̂ = (x − μ) / √(σ² + ε)`;
//! `a = γ_c · x̂ + β_c`; `y = a · sigmoid(a)`.

use multiversion::multiversion;
use rayon::prelude::*;

use crate::vector_math::{BLOCK, LANES, sigmoid};

/// The layout of one normalisation: `x [batch, channels, plane]`, `groups` dividing `channels`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NormShape {
    pub batch: usize,
    pub channels: usize,
    /// `H · W`.
    pub plane: usize,
    pub groups: usize,
    /// `ε`, added to `σ²`.
    pub epsilon: f64,
}

impl NormShape {
    fn group_len(&self) -> usize {
        self.channels / self.groups * self.plane
    }

    fn check(&self, x: &[f32], gamma: &[f32], beta: &[f32]) {
        assert!(
            self.groups > 0
                && self.channels > 0
                && self.plane > 0
                && self.channels.is_multiple_of(self.groups),
            "channels, groups dividing them and a non-empty plane: {self:?}"
        );
        assert_eq!(x.len(), self.batch * self.channels * self.plane, "x is [B, C, H·W]");
        assert!(gamma.len() == self.channels && beta.len() == self.channels, "γ and β are [C]");
    }

    /// `(μ, 1 / √(σ² + ε))` of one group's values. The sums are taken of the values less the
    /// group's first, so that a mean large against the spread keeps the variance's digits.
    fn statistics(&self, group: &[f32]) -> (f32, f32) {
        let shift = group[0];
        let (sum, squares) = shifted_sums(group, shift);
        let n = group.len() as f64;
        let mean = sum / n;
        let variance = (squares / n - mean * mean).max(0.0);
        ((shift as f64 + mean) as f32, (1.0 / (variance + self.epsilon).sqrt()) as f32)
    }
}

/// `(Σ d, Σ d²)` of `d = v − shift`: `f32` lanes over a block, added into `f64` totals per block.
#[multiversion(targets("x86_64+avx512f+avx512bw+avx512vl+avx2+fma", "x86_64+avx2+fma"))]
fn shifted_sums(values: &[f32], shift: f32) -> (f64, f64) {
    let (mut sum, mut squares) = ([0.0f64; LANES], [0.0f64; LANES]);
    let blocks = values.chunks_exact(BLOCK);
    let rest = blocks.remainder();
    for block in blocks {
        let (mut block_sum, mut block_squares) = ([0.0f32; LANES], [0.0f32; LANES]);
        for chunk in block.chunks_exact(LANES) {
            for lane in 0..LANES {
                let d = chunk[lane] - shift;
                block_sum[lane] += d;
                block_squares[lane] += d * d;
            }
        }
        for lane in 0..LANES {
            sum[lane] += block_sum[lane] as f64;
            squares[lane] += block_squares[lane] as f64;
        }
    }
    let (mut sum, mut squares) = (sum.iter().sum::<f64>(), squares.iter().sum::<f64>());
    for &v in rest {
        let d = (v - shift) as f64;
        sum += d;
        squares += d * d;
    }
    (sum, squares)
}

/// `y = silu(scale · x + shift)` over one channel's plane.
#[multiversion(targets("x86_64+avx512f+avx512bw+avx512vl+avx2+fma", "x86_64+avx2+fma"))]
fn affine_silu(y: &mut [f32], x: &[f32], scale: f32, shift: f32) {
    for (y, &x) in y.iter_mut().zip(x) {
        let a = x * scale + shift;
        *y = a * sigmoid(a);
    }
}

/// One channel's plane of the backward pass: with `x̂ = (x − μ) · inv_std`, `a = γ · x̂ + β` and
/// `da = dy · silu'(a)`, writes `dx̂ = γ · da` and returns `(Σ da · x̂, Σ da)`.
#[multiversion(targets("x86_64+avx512f+avx512bw+avx512vl+avx2+fma", "x86_64+avx2+fma"))]
fn affine_silu_backward(
    dxhat: &mut [f32],
    x: &[f32],
    dy: &[f32],
    [mean, inv_std, gamma, beta]: [f32; 4],
) -> (f64, f64) {
    let element = |x: f32, dy: f32| {
        let xhat = (x - mean) * inv_std;
        let a = gamma * xhat + beta;
        let s = sigmoid(a);
        (xhat, dy * s * (1.0 + a * (1.0 - s)))
    };
    // `f32` lanes over a block, added into `f64` totals per block.
    let (mut da_xhat, mut da_sum) = ([0.0f64; LANES], [0.0f64; LANES]);
    let mut chunks = dxhat.chunks_exact_mut(BLOCK);
    let (x_chunks, dy_chunks) = (x.chunks_exact(BLOCK), dy.chunks_exact(BLOCK));
    let (x_rest, dy_rest) = (x_chunks.remainder(), dy_chunks.remainder());
    for ((dxhat, x), dy) in chunks.by_ref().zip(x_chunks).zip(dy_chunks) {
        let (mut block_xhat, mut block_sum) = ([0.0f32; LANES], [0.0f32; LANES]);
        for ((dxhat, x), dy) in
            dxhat.chunks_exact_mut(LANES).zip(x.chunks_exact(LANES)).zip(dy.chunks_exact(LANES))
        {
            for lane in 0..LANES {
                let (xhat, da) = element(x[lane], dy[lane]);
                block_xhat[lane] += da * xhat;
                block_sum[lane] += da;
                dxhat[lane] = gamma * da;
            }
        }
        for lane in 0..LANES {
            da_xhat[lane] += block_xhat[lane] as f64;
            da_sum[lane] += block_sum[lane] as f64;
        }
    }
    let (mut da_xhat, mut da_sum) = (da_xhat.iter().sum::<f64>(), da_sum.iter().sum::<f64>());
    for ((dxhat, &x), &dy) in chunks.into_remainder().iter_mut().zip(x_rest).zip(dy_rest) {
        let (xhat, da) = element(x, dy);
        da_xhat += (da * xhat) as f64;
        da_sum += da as f64;
        *dxhat = gamma * da;
    }
    (da_xhat, da_sum)
}

/// `dx = inv_std · (dx̂ − mean(dx̂) − x̂ · mean(dx̂ · x̂))` over one group, in place.
#[multiversion(targets("x86_64+avx512f+avx512bw+avx512vl+avx2+fma", "x86_64+avx2+fma"))]
fn group_backward(dx: &mut [f32], x: &[f32], [mean, inv_std, mean_dxhat, mean_dot]: [f32; 4]) {
    for (dx, &x) in dx.iter_mut().zip(x) {
        let xhat = (x - mean) * inv_std;
        *dx = inv_std * (*dx - mean_dxhat - xhat * mean_dot);
    }
}

/// `silu(group_norm(x))`, `[B, C, H·W]`.
pub fn forward(shape: &NormShape, x: &[f32], gamma: &[f32], beta: &[f32]) -> Vec<f32> {
    shape.check(x, gamma, beta);
    let (group_len, per_group) = (shape.group_len(), shape.channels / shape.groups);
    let mut y = vec![0.0f32; x.len()];
    y.par_chunks_mut(group_len).zip(x.par_chunks(group_len)).enumerate().for_each(|(index, (y, x))| {
        let (mean, inv_std) = shape.statistics(x);
        let first = index % shape.groups * per_group;
        for (channel, (y, x)) in y.chunks_mut(shape.plane).zip(x.chunks(shape.plane)).enumerate() {
            let scale = inv_std * gamma[first + channel];
            let shift = beta[first + channel] - mean * scale;
            affine_silu(y, x, scale, shift);
        }
    });
    y
}

/// The gradients `(dx, dγ, dβ)` of [`forward`] given `dy`, the gradient of its output.
pub fn backward(
    shape: &NormShape,
    x: &[f32],
    gamma: &[f32],
    beta: &[f32],
    dy: &[f32],
) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    shape.check(x, gamma, beta);
    assert_eq!(dy.len(), x.len(), "dy is [B, C, H·W]");
    let (group_len, per_group) = (shape.group_len(), shape.channels / shape.groups);
    let mut dx = vec![0.0f32; x.len()];
    // Each group's `(Σ da · x̂, Σ da)` per channel, summed over the batch afterwards in order.
    let shares: Vec<Vec<(f64, f64)>> = dx
        .par_chunks_mut(group_len)
        .zip(x.par_chunks(group_len))
        .zip(dy.par_chunks(group_len))
        .enumerate()
        .map(|(index, ((dx, x), dy))| {
            let (mean, inv_std) = shape.statistics(x);
            let first = index % shape.groups * per_group;
            let mut per_channel = vec![(0.0f64, 0.0f64); per_group];
            // dx holds dx̂ = γ · da first; Σ dx̂ and Σ dx̂ · x̂ over the group.
            let (mut sum, mut dot) = (0.0f64, 0.0f64);
            let channels = dx.chunks_mut(shape.plane).zip(x.chunks(shape.plane)).zip(dy.chunks(shape.plane));
            for (channel, ((dx, x), dy)) in channels.enumerate() {
                let (g, b) = (gamma[first + channel], beta[first + channel]);
                let (da_xhat, da_sum) = affine_silu_backward(dx, x, dy, [mean, inv_std, g, b]);
                per_channel[channel] = (da_xhat, da_sum);
                sum += da_sum * g as f64;
                dot += da_xhat * g as f64;
            }
            let n = x.len() as f64;
            let (mean_dxhat, mean_dot) = ((sum / n) as f32, (dot / n) as f32);
            group_backward(dx, x, [mean, inv_std, mean_dxhat, mean_dot]);
            per_channel
        })
        .collect();
    let (mut dgamma, mut dbeta) = (vec![0.0f64; shape.channels], vec![0.0f64; shape.channels]);
    for (index, share) in shares.iter().enumerate() {
        let first = index % shape.groups * per_group;
        for (channel, &(da_xhat, da_sum)) in share.iter().enumerate() {
            dgamma[first + channel] += da_xhat;
            dbeta[first + channel] += da_sum;
        }
    }
    let to_f32 = |v: Vec<f64>| v.into_iter().map(|v| v as f32).collect();
    (dx, to_f32(dgamma), to_f32(dbeta))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `silu(group_norm(x))` by its definition, in f64.
    fn reference(shape: &NormShape, x: &[f64], gamma: &[f64], beta: &[f64]) -> Vec<f64> {
        let (group_len, per_group) = (shape.group_len(), shape.channels / shape.groups);
        let mut y = vec![0.0; x.len()];
        for (index, (y, x)) in y.chunks_mut(group_len).zip(x.chunks(group_len)).enumerate() {
            let n = x.len() as f64;
            let mean = x.iter().sum::<f64>() / n;
            let variance = x.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n;
            for (i, (y, x)) in y.iter_mut().zip(x).enumerate() {
                let channel = index % shape.groups * per_group + i / shape.plane;
                let a = gamma[channel] * (x - mean) / (variance + shape.epsilon).sqrt() + beta[channel];
                *y = a / (1.0 + (-a).exp());
            }
        }
        y
    }

    fn values(n: usize, seed: usize, scale: f64) -> Vec<f64> {
        (0..n).map(|i| ((((i * 37 + seed * 11) % 23) as f64 - 11.0) / 13.0 + 0.3) * scale).collect()
    }

    fn shapes() -> Vec<NormShape> {
        let s = |batch, channels, plane, groups| NormShape { batch, channels, plane, groups, epsilon: 1e-6 };
        // The last plane spans a backward block and a remainder.
        vec![s(2, 4, 6, 2), s(3, 6, 5, 3), s(1, 4, 7, 1), s(2, 3, 4, 3), s(1, 2, BLOCK + LANES + 3, 2)]
    }

    fn as_f32(v: &[f64]) -> Vec<f32> {
        v.iter().map(|&v| v as f32).collect()
    }

    #[test]
    fn the_forward_pass_is_silu_of_the_group_norm() {
        for shape in shapes() {
            let x = values(shape.batch * shape.channels * shape.plane, 1, 2.0);
            let (gamma, beta) = (values(shape.channels, 2, 1.5), values(shape.channels, 3, 1.0));
            let y = forward(&shape, &as_f32(&x), &as_f32(&gamma), &as_f32(&beta));
            let expected = reference(&shape, &x, &gamma, &beta);
            let err = y.iter().zip(&expected).map(|(a, b)| (*a as f64 - b).abs()).fold(0.0, f64::max);
            assert!(err < 1e-5, "{shape:?}: max error {err}");
        }
    }

    #[test]
    fn a_mean_far_from_zero_keeps_the_variance() {
        // Values 100 ± 1 over more than a block: E[x²] − μ² of unshifted f32 sums would lose
        // about three digits of the variance here.
        let shape = NormShape { batch: 1, channels: 2, plane: 3 * BLOCK, groups: 1, epsilon: 1e-6 };
        let x = as_f32(
            &values(shape.channels * shape.plane, 8, 1.0).iter().map(|v| v + 100.0).collect::<Vec<_>>(),
        );
        let (gamma, beta) = (vec![1.0f32; 2], vec![0.0f32; 2]);
        let y = forward(&shape, &x, &gamma, &beta);
        let as_f64 = |v: &[f32]| v.iter().map(|&v| v as f64).collect::<Vec<_>>();
        let expected = reference(&shape, &as_f64(&x), &as_f64(&gamma), &as_f64(&beta));
        let err = y.iter().zip(&expected).map(|(a, b)| (*a as f64 - b).abs()).fold(0.0, f64::max);
        assert!(err < 2e-5, "max error {err}");
    }

    #[test]
    fn the_gradients_match_finite_differences() {
        for shape in shapes() {
            let x = values(shape.batch * shape.channels * shape.plane, 4, 2.0);
            let (gamma, beta) = (values(shape.channels, 5, 1.5), values(shape.channels, 6, 1.0));
            // The loss Σ r · y: its gradient with respect to the output is r.
            let r = values(x.len(), 7, 1.0);
            let loss = |x: &[f64], gamma: &[f64], beta: &[f64]| -> f64 {
                reference(&shape, x, gamma, beta).iter().zip(&r).map(|(y, r)| y * r).sum()
            };
            let (dx, dgamma, dbeta) =
                backward(&shape, &as_f32(&x), &as_f32(&gamma), &as_f32(&beta), &as_f32(&r));
            let h = 1e-5;
            let numeric = |i: usize, which: usize| {
                let mut plus = [x.clone(), gamma.clone(), beta.clone()];
                let mut minus = plus.clone();
                plus[which][i] += h;
                minus[which][i] -= h;
                (loss(&plus[0], &plus[1], &plus[2]) - loss(&minus[0], &minus[1], &minus[2])) / (2.0 * h)
            };
            for (which, analytic) in [(0, &dx), (1, &dgamma), (2, &dbeta)] {
                for (i, a) in analytic.iter().enumerate() {
                    let n = numeric(i, which);
                    assert!(
                        (*a as f64 - n).abs() < 1e-4 * (1.0 + n.abs()),
                        "{shape:?} input {which} [{i}]: {a} vs {n}"
                    );
                }
            }
        }
    }
}
