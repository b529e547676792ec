//! Normalisation over the last dimension as one burn operation on the CPU backends, forward and
//! backward each one pass over the rows: LayerNorm (`nn.LayerNorm`, the vision tower's) and
//! RMSNorm (`Qwen3VLTextRMSNorm`, the decoder's), which burn composes from about eight
//! operations each way. Other devices (wgpu) get the same functions in burn's operations.
//!
//! Per row `x` of width `n`: LayerNorm `x̂ = (x − mean x) / σ`, `σ = √(var x + ε)`,
//! `y = γ x̂ + β`; RMSNorm `x̂ = x / σ`, `σ = √(mean x² + ε)`, `y = γ x̂`. With `g = γ dy`:
//! `dx = (g − mean g − x̂ · mean(g x̂)) / σ` (LayerNorm; RMSNorm without `mean g`),
//! `dγ = Σ_rows dy x̂`, `dβ = Σ_rows dy`.

use burn::backend::autodiff::NodeId;
use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::tensor::FloatTensor;
use burn::backend::{Autodiff, AutodiffBackend, Dispatch, TensorMetadata};
use burn::prelude::*;
use multiversion::multiversion;
use occ_vqvae::cpu_kernels::{SliceBackend, on_kernel_backend};
use rayon::prelude::*;

pub use extension::NormKernel;

#[allow(deprecated)]
mod extension {
    use burn::backend::tensor::FloatTensor;
    use burn::backend::{Backend, backend_extension};

    #[backend_extension(Flex, NdArray: cfg(feature = "ndarray"), Autodiff)]
    pub trait NormKernel: Backend {
        /// LayerNorm (`centred`, with `beta`) or RMSNorm (`beta` unused) of `x [.., n]` over its
        /// last dimension, `gamma` and `beta` `[n]`.
        fn kernel_norm(
            x: FloatTensor<Self>,
            gamma: FloatTensor<Self>,
            beta: FloatTensor<Self>,
            centred: bool,
            epsilon: f64,
        ) -> FloatTensor<Self>;
    }
}

/// Rows handed to one thread at a time.
const ROWS_PER_TASK: usize = 256;

/// `(x̂, 1 / σ)` of one row, `x̂` into `normed`.
#[inline(always)]
fn normalise(x: &[f32], centred: bool, epsilon: f32, normed: &mut [f32]) -> f32 {
    let n = x.len() as f32;
    let mean = if centred { x.iter().sum::<f32>() / n } else { 0.0 };
    let variance = x.iter().map(|v| (v - mean) * (v - mean)).sum::<f32>() / n;
    let inverse = 1.0 / (variance + epsilon).sqrt();
    normed.iter_mut().zip(x).for_each(|(o, v)| *o = (v - mean) * inverse);
    inverse
}

/// `y` of `x [rows, n]`.
pub fn forward(x: &[f32], gamma: &[f32], beta: Option<&[f32]>, epsilon: f32) -> Vec<f32> {
    let n = gamma.len();
    let mut y = vec![0.0f32; x.len()];
    y.par_chunks_mut(ROWS_PER_TASK * n)
        .zip(x.par_chunks(ROWS_PER_TASK * n))
        .for_each(|(y, x)| forward_rows(x, gamma, beta, epsilon, y));
    y
}

#[multiversion(targets("x86_64+avx512f+avx512bw+avx512vl+avx2+fma", "x86_64+avx2+fma"))]
fn forward_rows(x: &[f32], gamma: &[f32], beta: Option<&[f32]>, epsilon: f32, y: &mut [f32]) {
    let n = gamma.len();
    for (x, y) in x.chunks_exact(n).zip(y.chunks_exact_mut(n)) {
        normalise(x, beta.is_some(), epsilon, y);
        y.iter_mut().zip(gamma).for_each(|(y, g)| *y *= g);
        if let Some(beta) = beta {
            y.iter_mut().zip(beta).for_each(|(y, b)| *y += b);
        }
    }
}

/// `(dx, dγ, dβ)` of `x [rows, n]` from `dy`.
pub fn backward(
    x: &[f32],
    gamma: &[f32],
    centred: bool,
    epsilon: f32,
    dy: &[f32],
) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    let n = gamma.len();
    let mut dx = vec![0.0f32; x.len()];
    let partials: Vec<(Vec<f32>, Vec<f32>)> = dx
        .par_chunks_mut(ROWS_PER_TASK * n)
        .zip(x.par_chunks(ROWS_PER_TASK * n).zip(dy.par_chunks(ROWS_PER_TASK * n)))
        .map(|(dx, (x, dy))| backward_rows(x, gamma, centred, epsilon, dy, dx))
        .collect();
    let (mut dgamma, mut dbeta) = (vec![0.0f32; n], vec![0.0f32; n]);
    for (g, b) in partials {
        dgamma.iter_mut().zip(g).for_each(|(t, v)| *t += v);
        dbeta.iter_mut().zip(b).for_each(|(t, v)| *t += v);
    }
    (dx, dgamma, dbeta)
}

/// `dx` of some rows into `dx`; returns their `(dγ, dβ)` sums.
#[multiversion(targets("x86_64+avx512f+avx512bw+avx512vl+avx2+fma", "x86_64+avx2+fma"))]
fn backward_rows(
    x: &[f32],
    gamma: &[f32],
    centred: bool,
    epsilon: f32,
    dy: &[f32],
    dx: &mut [f32],
) -> (Vec<f32>, Vec<f32>) {
    let n = gamma.len();
    let (mut dgamma, mut dbeta) = (vec![0.0f32; n], vec![0.0f32; n]);
    let (mut normed, mut g) = (vec![0.0f32; n], vec![0.0f32; n]);
    for ((x, dy), dx) in x.chunks_exact(n).zip(dy.chunks_exact(n)).zip(dx.chunks_exact_mut(n)) {
        let inverse = normalise(x, centred, epsilon, &mut normed);
        g.iter_mut().zip(dy).zip(gamma).for_each(|((g, d), w)| *g = d * w);
        let mean_g = if centred { g.iter().sum::<f32>() / n as f32 } else { 0.0 };
        let mean_gx = g.iter().zip(&normed).map(|(g, x)| g * x).sum::<f32>() / n as f32;
        dx.iter_mut()
            .zip(&g)
            .zip(&normed)
            .for_each(|((dx, g), x)| *dx = (g - mean_g - x * mean_gx) * inverse);
        dgamma.iter_mut().zip(dy).zip(&normed).for_each(|((t, d), x)| *t += d * x);
        dbeta.iter_mut().zip(dy).for_each(|(t, d)| *t += d);
    }
    (dgamma, dbeta)
}

macro_rules! slice_backend_norm {
    ($backend:ty) => {
        impl NormKernel for $backend {
            fn kernel_norm(
                x: FloatTensor<Self>,
                gamma: FloatTensor<Self>,
                beta: FloatTensor<Self>,
                centred: bool,
                epsilon: f64,
            ) -> FloatTensor<Self> {
                type B = $backend;
                let shape = x.shape();
                let beta = <B as SliceBackend>::values(&beta);
                let y = forward(
                    &<B as SliceBackend>::values(&x),
                    &<B as SliceBackend>::values(&gamma),
                    centred.then_some(&beta[..]),
                    epsilon as f32,
                );
                <B as SliceBackend>::tensor(y, shape)
            }
        }
    };
}

slice_backend_norm!(burn::backend::Flex);
#[cfg(feature = "ndarray")]
#[allow(deprecated)]
mod ndarray_norm {
    use super::*;
    slice_backend_norm!(burn::backend::NdArray);
}

#[derive(Debug)]
struct NormBackward;

impl<B: SliceBackend> Backward<B, 3> for NormBackward {
    /// `(x, γ)` as checkpointed nodes, whether centred, `ε`.
    type State = ([NodeId; 2], bool, f64);

    fn backward(self, ops: Ops<Self::State, 3>, grads: &mut Gradients, checkpointer: &mut Checkpointer) {
        let dy = grads.consume::<B>(&ops.node);
        let (states, centred, epsilon) = ops.state;
        let [x, gamma] = states.map(|state| checkpointer.retrieve_node_output::<FloatTensor<B>>(state));
        let (dx, dgamma, dbeta) =
            backward(&B::values(&x), &B::values(&gamma), centred, epsilon as f32, &B::values(&dy));
        let [node_x, node_gamma, node_beta] = ops.parents;
        for (node, gradient, shape) in
            [(node_x, dx, x.shape()), (node_gamma, dgamma, gamma.shape()), (node_beta, dbeta, gamma.shape())]
        {
            if let Some(node) = node {
                grads.register::<B>(node.id, B::tensor(gradient, shape));
            }
        }
    }
}

impl<B: SliceBackend + NormKernel, C: CheckpointStrategy> NormKernel for Autodiff<B, C> {
    fn kernel_norm(
        x: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        beta: FloatTensor<Self>,
        centred: bool,
        epsilon: f64,
    ) -> FloatTensor<Self> {
        let prepared =
            NormBackward.prepare::<C>([x.node(), gamma.node(), beta.node()]).compute_bound().stateful();
        let forward = |x, gamma, beta| {
            B::kernel_norm(Self::inner(x), Self::inner(gamma), Self::inner(beta), centred, epsilon)
        };
        match prepared {
            OpsKind::Tracked(mut prep) => {
                let state = ([prep.checkpoint(&x), prep.checkpoint(&gamma)], centred, epsilon);
                prep.finish(state, forward(x, gamma, beta))
            }
            OpsKind::UnTracked(prep) => prep.finish(forward(x, gamma, beta)),
        }
    }
}

/// LayerNorm (`beta` given) or RMSNorm of `x` over its last dimension: one kernel on a `flex` or
/// `ndarray` device in `f32`, `composed` (the same function in burn's operations) elsewhere.
pub fn norm<const D: usize>(
    x: Tensor<D>,
    gamma: Tensor<1>,
    beta: Option<Tensor<1>>,
    epsilon: f64,
    composed: impl FnOnce(Tensor<D>) -> Tensor<D>,
) -> Tensor<D> {
    let mut dtypes = vec![x.dtype(), gamma.dtype()];
    dtypes.extend(beta.as_ref().map(|b| b.dtype()));
    if !on_kernel_backend(x.device(), &dtypes) {
        return composed(x);
    }
    let centred = beta.is_some();
    // RMSNorm's unused shift: zeros outside the graph, so no gradient is registered for it.
    let beta = beta.unwrap_or_else(|| Tensor::zeros(gamma.dims(), &gamma.device()));
    Tensor::from_dispatch(<Dispatch as NormKernel>::kernel_norm(
        x.into_dispatch(),
        gamma.into_dispatch(),
        beta.into_dispatch(),
        centred,
        epsilon,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// LayerNorm or RMSNorm of one row in `f64` by its definition.
    fn reference(x: &[f32], gamma: &[f32], beta: Option<&[f32]>, epsilon: f64) -> Vec<f64> {
        let n = x.len() as f64;
        let x: Vec<f64> = x.iter().map(|&v| f64::from(v)).collect();
        let mean = if beta.is_some() { x.iter().sum::<f64>() / n } else { 0.0 };
        let variance = x.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n;
        let sigma = (variance + epsilon).sqrt();
        (0..x.len())
            .map(|i| (x[i] - mean) / sigma * f64::from(gamma[i]) + beta.map_or(0.0, |b| f64::from(b[i])))
            .collect()
    }

    fn values(n: usize, seed: u32) -> Vec<f32> {
        (0..n)
            .map(|i| (((i as u32).wrapping_mul(2_654_435_761) ^ seed) % 1000) as f32 / 250.0 - 2.0)
            .collect()
    }

    #[test]
    fn the_forward_equals_the_definition() {
        let (rows, n) = (600, 7);
        let (x, gamma, beta) = (values(rows * n, 1), values(n, 2), values(n, 3));
        for beta in [Some(&beta[..]), None] {
            let y = forward(&x, &gamma, beta, 1e-6);
            for r in 0..rows {
                let want = reference(&x[r * n..(r + 1) * n], &gamma, beta, 1e-6);
                for (got, want) in y[r * n..(r + 1) * n].iter().zip(want) {
                    assert!((f64::from(*got) - want).abs() < 1e-5, "row {r}: {got} vs {want}");
                }
            }
        }
    }

    #[test]
    fn the_backward_matches_central_differences() {
        let (rows, n) = (3, 5);
        let (x, gamma, beta, dy) = (values(rows * n, 4), values(n, 5), values(n, 6), values(rows * n, 7));
        for centred in [true, false] {
            let beta = centred.then_some(&beta[..]);
            let objective = |x: &[f32], gamma: &[f32], beta: Option<&[f32]>| -> f64 {
                (0..rows)
                    .flat_map(|r| reference(&x[r * n..(r + 1) * n], gamma, beta, 1e-6))
                    .zip(&dy)
                    .map(|(y, g)| y * f64::from(*g))
                    .sum()
            };
            let (dx, dgamma, dbeta) = backward(&x, &gamma, centred, 1e-6, &dy);
            let h = 1e-3f32;
            let numeric = |which: usize, i: usize| {
                let mut inputs = [x.clone(), gamma.clone(), beta.map_or(vec![0.0; n], <[f32]>::to_vec)];
                inputs[which][i] += h;
                let b = |v: &Vec<f32>| centred.then_some(v.clone());
                let up = objective(&inputs[0], &inputs[1], b(&inputs[2]).as_deref());
                inputs[which][i] -= 2.0 * h;
                let down = objective(&inputs[0], &inputs[1], b(&inputs[2]).as_deref());
                (up - down) / (2.0 * f64::from(h))
            };
            for (which, grad) in [(0, &dx), (1, &dgamma)].into_iter().chain(centred.then_some((2, &dbeta))) {
                for (i, &g) in grad.iter().enumerate() {
                    let want = numeric(which, i);
                    assert!(
                        (f64::from(g) - want).abs() < 2e-3 * (1.0 + want.abs()),
                        "input {which}[{i}]: {g} vs {want}"
                    );
                }
            }
        }
    }
}
