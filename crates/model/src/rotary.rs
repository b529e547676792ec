//! Rotary position embedding, `x · cos + rotate_half(x) · sin`, as one burn operation on the CPU
//! backends, forward and backward each one pass over `x`. burn composes it from two slices, a
//! negation, a concatenation, two products and a sum, and its backward pass writes each slice's
//! gradient into a zeroed tensor of the full size. Other devices (wgpu) get that composition.
//!
//! `x [.., d]` with `d` even; `cos` and `sin` have `x`'s rank, each dimension equal to `x`'s or 1
//! (broadcast), and carry no gradient (they come from positions). With `h = d / 2`,
//! `rotate_half(x)_j = −x_{j+h}` for `j < h` and `x_{j−h}` otherwise; its transpose is
//! `−rotate_half`, so the backward pass is `dx = dy · cos − rotate_half(dy · sin)`.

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

pub use extension::RotaryKernel;

#[allow(deprecated)]
mod extension {
    use burn::backend::tensor::FloatTensor;
    use burn::backend::{Backend, backend_extension};

    #[backend_extension(Flex, NdArray: cfg(feature = "ndarray"), Autodiff)]
    pub trait RotaryKernel: Backend {
        /// `x · cos + rotate_half(x) · sin`, `cos` and `sin` broadcast to `x`.
        fn kernel_rotary(
            x: FloatTensor<Self>,
            cos: FloatTensor<Self>,
            sin: FloatTensor<Self>,
        ) -> FloatTensor<Self>;
    }
}

/// Rows of `x` per parallel task: below about 64 K values one thread does it all.
const ROWS_PER_TASK: usize = 4096;

/// Which way a pass rotates.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Pass {
    /// `y = x · cos + rotate_half(x) · sin`.
    Forward,
    /// `dx = dy · cos − rotate_half(dy · sin)`.
    Transpose,
}

/// For each leading dimension of `x`, the stride of `cos`'s rows along it (0 where `cos` is
/// broadcast), and `x`'s sizes; the last dimension is the row.
fn row_strides(x: &[usize], c: &[usize]) -> Vec<(usize, usize)> {
    let lead = x.len() - 1;
    let mut out = vec![(0, 0); lead];
    let mut stride = 1;
    for i in (0..lead).rev() {
        out[i] = (x[i], if c[i] == 1 { 0 } else { stride });
        stride *= c[i];
    }
    out
}

/// `cos`'s row for `x`'s row `r`.
fn source_row(r: usize, strides: &[(usize, usize)]) -> usize {
    let (mut rest, mut row) = (r, 0);
    for &(size, stride) in strides.iter().rev() {
        row += (rest % size) * stride;
        rest /= size;
    }
    row
}

/// One row of `d` values: `out = x · c ± rotate_half(x · (1 or s)) · (s or 1)` as `pass` says.
#[multiversion(targets("x86_64+avx512f+avx512bw+avx512vl+avx2+fma", "x86_64+avx2+fma"))]
fn rotate_row(x: &[f32], c: &[f32], s: &[f32], out: &mut [f32], pass: Pass) {
    let h = x.len() / 2;
    let (x1, x2) = x.split_at(h);
    let (c1, c2) = c.split_at(h);
    let (s1, s2) = s.split_at(h);
    let (o1, o2) = out.split_at_mut(h);
    match pass {
        Pass::Forward => {
            for j in 0..h {
                o1[j] = x1[j] * c1[j] - x2[j] * s1[j];
                o2[j] = x2[j] * c2[j] + x1[j] * s2[j];
            }
        }
        Pass::Transpose => {
            for j in 0..h {
                o1[j] = x1[j] * c1[j] + x2[j] * s2[j];
                o2[j] = x2[j] * c2[j] - x1[j] * s1[j];
            }
        }
    }
}

/// The pass over every row of `x` (shape `x_shape`), with `cos` and `sin` of shape `c_shape`.
fn rotate(x: &[f32], x_shape: &[usize], cos: &[f32], sin: &[f32], c_shape: &[usize], pass: Pass) -> Vec<f32> {
    let d = x_shape[x_shape.len() - 1];
    let strides = row_strides(x_shape, c_shape);
    let mut out = vec![0.0; x.len()];
    let task = ROWS_PER_TASK * d;
    out.par_chunks_mut(task).zip(x.par_chunks(task)).enumerate().for_each(|(t, (out, x))| {
        for (i, (out, x)) in out.chunks_exact_mut(d).zip(x.chunks_exact(d)).enumerate() {
            let c = source_row(t * ROWS_PER_TASK + i, &strides) * d;
            rotate_row(x, &cos[c..c + d], &sin[c..c + d], out, pass);
        }
    });
    out
}

macro_rules! slice_backend_rotary {
    ($backend:ty) => {
        impl RotaryKernel for $backend {
            fn kernel_rotary(
                x: FloatTensor<Self>,
                cos: FloatTensor<Self>,
                sin: FloatTensor<Self>,
            ) -> FloatTensor<Self> {
                let (shape, c_shape) = (x.shape(), cos.shape());
                type S = $backend;
                let values = rotate(
                    &<S as SliceBackend>::values(&x),
                    &shape,
                    &<S as SliceBackend>::values(&cos),
                    &<S as SliceBackend>::values(&sin),
                    &c_shape,
                    Pass::Forward,
                );
                <S as SliceBackend>::tensor(values, shape)
            }
        }
    };
}

slice_backend_rotary!(burn::backend::Flex);
#[cfg(feature = "ndarray")]
#[allow(deprecated)]
mod ndarray_rotary {
    use super::*;
    slice_backend_rotary!(burn::backend::NdArray);
}

#[derive(Debug)]
struct RotaryBackward;

impl<B: SliceBackend> Backward<B, 1> for RotaryBackward {
    /// `cos` and `sin`.
    type State = (FloatTensor<B>, FloatTensor<B>);

    fn backward(self, ops: Ops<Self::State, 1>, grads: &mut Gradients, _: &mut Checkpointer) {
        let dy = grads.consume::<B>(&ops.node);
        let (cos, sin) = ops.state;
        if let [Some(node)] = ops.parents {
            let shape = dy.shape();
            let dx = rotate(
                &B::values(&dy),
                &shape,
                &B::values(&cos),
                &B::values(&sin),
                &cos.shape(),
                Pass::Transpose,
            );
            grads.register::<B>(node.id, B::tensor(dx, shape));
        }
    }
}

impl<B: SliceBackend + RotaryKernel, C: CheckpointStrategy> RotaryKernel for Autodiff<B, C> {
    fn kernel_rotary(
        x: FloatTensor<Self>,
        cos: FloatTensor<Self>,
        sin: FloatTensor<Self>,
    ) -> FloatTensor<Self> {
        let (cos, sin) = (Self::inner(cos), Self::inner(sin));
        match RotaryBackward.prepare::<C>([x.node()]).compute_bound().stateful() {
            OpsKind::Tracked(prep) => {
                prep.finish((cos.clone(), sin.clone()), B::kernel_rotary(Self::inner(x), cos, sin))
            }
            OpsKind::UnTracked(prep) => prep.finish(B::kernel_rotary(Self::inner(x), cos, sin)),
        }
    }
}

/// `[.., d]` → the same with its two halves swapped and the new first half negated.
pub fn rotate_half<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    let d = x.dims()[D - 1];
    let first = x.clone().narrow(D - 1, 0, d / 2);
    let second = x.narrow(D - 1, d / 2, d - d / 2);
    Tensor::cat(vec![second.neg(), first], D - 1)
}

/// `x · cos + rotate_half(x) · sin` (`cos` and `sin` broadcast to `x`, no gradient through them):
/// one kernel on a `flex` or `ndarray` device in `f32` when the last dimension is even and `cos`
/// and `sin` are untracked, burn's composition elsewhere.
pub fn apply_rotary<const D: usize>(x: Tensor<D>, cos: Tensor<D>, sin: Tensor<D>) -> Tensor<D> {
    let [xd, cd, sd] = [x.dims(), cos.dims(), sin.dims()];
    let broadcasts =
        (0..D).all(|i| cd[i] == sd[i] && (cd[i] == xd[i] || cd[i] == 1)) && cd[D - 1] == xd[D - 1];
    let fused = broadcasts
        && xd[D - 1] % 2 == 0
        && !cos.is_require_grad()
        && !sin.is_require_grad()
        && on_kernel_backend(x.device(), &[x.dtype(), cos.dtype(), sin.dtype()]);
    if !fused {
        return x.clone() * cos + rotate_half(x) * sin;
    }
    Tensor::from_dispatch(<Dispatch as RotaryKernel>::kernel_rotary(
        x.into_dispatch(),
        cos.into_dispatch(),
        sin.into_dispatch(),
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The definition, one value at a time, in `f64`.
    fn reference(x: &[f64], c: &[f64], s: &[f64]) -> Vec<f64> {
        let h = x.len() / 2;
        (0..x.len()).map(|j| x[j] * c[j] + if j < h { -x[j + h] } else { x[j - h] } * s[j]).collect()
    }

    fn values(n: usize, seed: u32) -> Vec<f32> {
        (0..n)
            .map(|i| (((i as u32).wrapping_mul(2_654_435_761) ^ seed) % 1000) as f32 / 500.0 - 1.0)
            .collect()
    }

    #[test]
    fn the_forward_equals_the_definition_with_broadcast_rows() {
        // x [2, 3, 4, 8]; cos and sin [2, 1, 4, 8]: one row per (batch, position), shared by heads.
        let (xs, cs) = ([2, 3, 4, 8], [2, 1, 4, 8]);
        let (x, c, s) = (values(192, 1), values(64, 2), values(64, 3));
        let got = rotate(&x, &xs, &c, &s, &cs, Pass::Forward);
        for b in 0..2 {
            for head in 0..3 {
                for p in 0..4 {
                    let xr = ((b * 3 + head) * 4 + p) * 8;
                    let cr = (b * 4 + p) * 8;
                    let f =
                        |v: &[f32], r: usize| v[r..r + 8].iter().map(|&v| f64::from(v)).collect::<Vec<_>>();
                    let want = reference(&f(&x, xr), &f(&c, cr), &f(&s, cr));
                    for (g, w) in got[xr..xr + 8].iter().zip(want) {
                        assert!((f64::from(*g) - w).abs() < 1e-6, "{g} against {w}");
                    }
                }
            }
        }
    }

    #[test]
    fn the_backward_is_the_transpose_of_the_forward() {
        // ⟨rotate(x), y⟩ = ⟨x, rotate_transpose(y)⟩ for every x and y, across parallel tasks.
        let (xs, cs) = ([ROWS_PER_TASK + 3, 2, 4], [ROWS_PER_TASK + 3, 1, 4]);
        let n = xs.iter().product();
        let (x, y) = (values(n, 4), values(n, 5));
        let (c, s) = (values(n / 2, 6), values(n / 2, 7));
        let dot =
            |a: &[f32], b: &[f32]| a.iter().zip(b).map(|(&a, &b)| f64::from(a) * f64::from(b)).sum::<f64>();
        let forward = dot(&rotate(&x, &xs, &c, &s, &cs, Pass::Forward), &y);
        let transpose = dot(&x, &rotate(&y, &xs, &c, &s, &cs, Pass::Transpose));
        assert!((forward - transpose).abs() < 1e-6 * forward.abs().max(1.0), "{forward} against {transpose}");
    }
}
