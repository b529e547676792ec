//! GELU as one burn operation on the CPU backends, forward and backward each one vectorised pass,
//! in both forms Qwen3-VL and SPAN-Nav use: the tanh approximation (`gelu_pytorch_tanh`, the
//! vision MLP's activation), which burn composes from six operations whose `tanh` and `powf` run
//! one libm call per element, and the exact `x Φ(x)` (`nn.GELU()`: the vision merger, the
//! projectors and the action head), which burn composes from five around a libm `erf` per
//! element. Other devices (wgpu) get burn's `gelu_approximate` and `gelu`.
//!
//! Tanh form: `gelu(x) = ½ x (1 + tanh u) = x σ(2u)`, `u = √(2/π) (x + 0.044715 x³)`, computed
//! through the logistic `σ` so that neither tail cancels. Exact form: `Φ(x) = ½ erfc(−x/√2)`, with
//! `erfc` by the Chebyshev fit of Numerical Recipes (`erfcc`, fractional error below 1.2e-7
//! everywhere), so that the left tail keeps its relative precision where `1 + erf` would cancel.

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
use occ_vqvae::vector_math::{exp, sigmoid};
use rayon::prelude::*;

pub use extension::GeluKernel;

#[allow(deprecated)]
mod extension {
    use burn::backend::tensor::FloatTensor;
    use burn::backend::{Backend, backend_extension};

    #[backend_extension(Flex, NdArray: cfg(feature = "ndarray"), Autodiff)]
    pub trait GeluKernel: Backend {
        /// `gelu_pytorch_tanh`, element-wise.
        fn kernel_gelu_tanh(x: FloatTensor<Self>) -> FloatTensor<Self>;
        /// The exact GELU, `x Φ(x)`, element-wise.
        fn kernel_gelu_erf(x: FloatTensor<Self>) -> FloatTensor<Self>;
    }
}

const SQRT_2_OVER_PI: f32 = 0.797_884_6;
const CUBIC: f32 = 0.044_715;

/// `σ(2u) = (1 + tanh u) / 2`, `u` of `x`, as `1 / (1 + e^(−2u))`: no cancellation where
/// `tanh u` nears −1.
#[inline(always)]
fn half_one_plus_tanh(x: f32) -> f32 {
    sigmoid(2.0 * SQRT_2_OVER_PI * (x + CUBIC * x * x * x))
}

const FRAC_1_SQRT_2: f32 = std::f32::consts::FRAC_1_SQRT_2;
/// `1 / √(2π)`.
const FRAC_1_SQRT_2PI: f32 = 0.398_942_3;

/// `erfc(a)` for `a ≥ 0` (Numerical Recipes' `erfcc`).
#[inline(always)]
fn erfc_nonnegative(a: f32) -> f32 {
    let t = 1.0 / (1.0 + 0.5 * a);
    let p = -1.265_512_2
        + t * (1.000_023_7
            + t * (0.374_091_96
                + t * (0.096_784_18
                    + t * (-0.186_288_06
                        + t * (0.278_868_07
                            + t * (-1.135_204
                                + t * (1.488_515_9 + t * (-0.822_152_23 + t * 0.170_872_77))))))));
    t * exp(p - a * a)
}

/// `Φ(x) = ½ erfc(−x/√2)`.
#[inline(always)]
fn normal_cdf(x: f32) -> f32 {
    let half = 0.5 * erfc_nonnegative(x.abs() * FRAC_1_SQRT_2);
    if x < 0.0 { half } else { 1.0 - half }
}

/// The two forms of GELU.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Form {
    /// `gelu_pytorch_tanh`, `x σ(2u)`.
    Tanh,
    /// The exact `x Φ(x)`.
    Erf,
}

/// Values per parallel task: below this one thread does it all.
const CHUNK: usize = 16 * 1024;

/// The forward of one chunk. Plain loops over slices, so that the whole body is compiled with
/// the clone's target features (an iterator's `collect` is a generic function of its own).
#[multiversion(targets("x86_64+avx512f+avx512bw+avx512vl+avx2+fma", "x86_64+avx2+fma"))]
fn forward_chunk(form: Form, x: &[f32], out: &mut [f32]) {
    match form {
        Form::Tanh => {
            for (o, &x) in out.iter_mut().zip(x) {
                *o = x * half_one_plus_tanh(x);
            }
        }
        Form::Erf => {
            for (o, &x) in out.iter_mut().zip(x) {
                *o = x * normal_cdf(x);
            }
        }
    }
}

/// `dy · gelu'(x)` of one chunk: for the tanh form `gelu'(x) = s + 2 x s (1 − s) u'(x)` with
/// `s = σ(2u)`; for the exact one `gelu'(x) = Φ(x) + x φ(x)`.
#[multiversion(targets("x86_64+avx512f+avx512bw+avx512vl+avx2+fma", "x86_64+avx2+fma"))]
fn backward_chunk(form: Form, x: &[f32], dy: &[f32], out: &mut [f32]) {
    match form {
        Form::Tanh => {
            for ((o, &x), &g) in out.iter_mut().zip(x).zip(dy) {
                let s = half_one_plus_tanh(x);
                let du = SQRT_2_OVER_PI * (1.0 + 3.0 * CUBIC * x * x);
                *o = g * (s + 2.0 * x * s * (1.0 - s) * du);
            }
        }
        Form::Erf => {
            for ((o, &x), &g) in out.iter_mut().zip(x).zip(dy) {
                *o = g * (normal_cdf(x) + x * FRAC_1_SQRT_2PI * exp(-0.5 * x * x));
            }
        }
    }
}

/// The GELU of each element of `x`, chunks in parallel.
pub fn forward(form: Form, x: &[f32]) -> Vec<f32> {
    let mut out = vec![0.0; x.len()];
    out.par_chunks_mut(CHUNK).zip(x.par_chunks(CHUNK)).for_each(|(out, x)| forward_chunk(form, x, out));
    out
}

/// `dy · gelu'(x)` of each element, chunks in parallel.
pub fn backward(form: Form, x: &[f32], dy: &[f32]) -> Vec<f32> {
    let mut out = vec![0.0; x.len()];
    out.par_chunks_mut(CHUNK)
        .zip(x.par_chunks(CHUNK).zip(dy.par_chunks(CHUNK)))
        .for_each(|(out, (x, dy))| backward_chunk(form, x, dy, out));
    out
}

macro_rules! slice_backend_gelu {
    ($backend:ty) => {
        impl GeluKernel for $backend {
            fn kernel_gelu_tanh(x: FloatTensor<Self>) -> FloatTensor<Self> {
                let shape = x.shape();
                <$backend as SliceBackend>::tensor(
                    forward(Form::Tanh, &<$backend as SliceBackend>::values(&x)),
                    shape,
                )
            }

            fn kernel_gelu_erf(x: FloatTensor<Self>) -> FloatTensor<Self> {
                let shape = x.shape();
                <$backend as SliceBackend>::tensor(
                    forward(Form::Erf, &<$backend as SliceBackend>::values(&x)),
                    shape,
                )
            }
        }
    };
}

slice_backend_gelu!(burn::backend::Flex);
#[cfg(feature = "ndarray")]
#[allow(deprecated)]
mod ndarray_gelu {
    use super::*;
    slice_backend_gelu!(burn::backend::NdArray);
}

/// The backward pass of a GELU of the form given.
#[derive(Debug)]
struct GeluBackward {
    form: Form,
}

impl<B: SliceBackend> Backward<B, 1> for GeluBackward {
    type State = NodeId;

    fn backward(self, ops: Ops<Self::State, 1>, grads: &mut Gradients, checkpointer: &mut Checkpointer) {
        let dy = grads.consume::<B>(&ops.node);
        let x = checkpointer.retrieve_node_output::<FloatTensor<B>>(ops.state);
        if let [Some(node)] = ops.parents {
            let (x_values, dy) = (B::values(&x), B::values(&dy));
            let dx = backward(self.form, &x_values, &dy);
            grads.register::<B>(node.id, B::tensor(dx, x.shape()));
        }
    }
}

/// `f(x)` on the inner backend, recorded with `GeluBackward { form }`.
fn tracked<B: SliceBackend + GeluKernel, C: CheckpointStrategy>(
    x: FloatTensor<Autodiff<B, C>>,
    form: Form,
    f: fn(FloatTensor<B>) -> FloatTensor<B>,
) -> FloatTensor<Autodiff<B, C>> {
    match (GeluBackward { form }).prepare::<C>([x.node()]).compute_bound().stateful() {
        OpsKind::Tracked(mut prep) => {
            let state = prep.checkpoint(&x);
            prep.finish(state, f(Autodiff::<B, C>::inner(x)))
        }
        OpsKind::UnTracked(prep) => prep.finish(f(Autodiff::<B, C>::inner(x))),
    }
}

impl<B: SliceBackend + GeluKernel, C: CheckpointStrategy> GeluKernel for Autodiff<B, C> {
    fn kernel_gelu_tanh(x: FloatTensor<Self>) -> FloatTensor<Self> {
        tracked::<B, C>(x, Form::Tanh, B::kernel_gelu_tanh)
    }

    fn kernel_gelu_erf(x: FloatTensor<Self>) -> FloatTensor<Self> {
        tracked::<B, C>(x, Form::Erf, B::kernel_gelu_erf)
    }
}

/// The exact GELU, `x Φ(x)` (`nn.GELU()`): one kernel on a `flex` or `ndarray` device in `f32`,
/// burn's `gelu` elsewhere.
pub fn gelu<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    if !on_kernel_backend(x.device(), &[x.dtype()]) {
        return burn::tensor::activation::gelu(x);
    }
    Tensor::from_dispatch(<Dispatch as GeluKernel>::kernel_gelu_erf(x.into_dispatch()))
}

/// `gelu_pytorch_tanh(x)`: one kernel on a `flex` or `ndarray` device in `f32`, burn's
/// `gelu_approximate` elsewhere.
pub fn gelu_tanh<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    if !on_kernel_backend(x.device(), &[x.dtype()]) {
        return burn::tensor::activation::gelu_approximate(x);
    }
    Tensor::from_dispatch(<Dispatch as GeluKernel>::kernel_gelu_tanh(x.into_dispatch()))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// In `f64` through the logistic, which equals `½ x (1 + tanh u)` without its cancellation.
    fn reference(x: f64) -> f64 {
        x / (1.0 + (-2.0 * 0.797_884_560_802_865_4 * (x + 0.044_715 * x.powi(3))).exp())
    }

    #[test]
    fn the_forward_is_within_1e_6_of_the_double_precision_value_and_saturates() {
        let xs: Vec<f32> = (-4000..=4000).map(|i| i as f32 / 400.0).chain([-1e4, 1e4, -1e30, 1e30]).collect();
        for (&x, y) in xs.iter().zip(forward(Form::Tanh, &xs)) {
            let want = reference(f64::from(x));
            assert!((f64::from(y) - want).abs() <= 1e-6 * want.abs() + 1e-9, "gelu({x}) = {y}, want {want}");
        }
    }

    /// `x Φ(x)` in `f64`, `Φ` through libm's `erfc` (no cancellation in the left tail).
    fn reference_erf(x: f64) -> f64 {
        x * 0.5 * libm::erfc(-x / std::f64::consts::SQRT_2)
    }

    /// Within 4e-7 of the value, relatively, near the origin; in the left tail the `f32` rounding
    /// of `x²/2` in the exponent adds about `x² ε / 2` (`ε` = 1.2e-7), where burn's `1 + erf`
    /// rounds to 0 from x ≈ −5.5 on.
    #[test]
    fn the_exact_forward_keeps_its_relative_precision_in_both_tails() {
        // Several parallel chunks.
        let xs: Vec<f32> =
            (-20_000..=20_000).map(|i| i as f32 / 2000.0).chain([-30.0, -1e4, 1e4, -1e30, 1e30]).collect();
        for (&x, y) in xs.iter().zip(forward(Form::Erf, &xs)) {
            let want = reference_erf(f64::from(x));
            let tolerance = (4e-7 + 1.2e-7 * f64::from(x).powi(2)) * want.abs() + 1e-37;
            assert!((f64::from(y) - want).abs() <= tolerance, "gelu({x}) = {y}, want {want}");
        }
    }

    #[test]
    fn the_exact_backward_matches_central_differences() {
        let xs: Vec<f32> = (-300..=300).map(|i| i as f32 / 50.0).collect();
        let grads = backward(Form::Erf, &xs, &vec![1.0; xs.len()]);
        for (&x, g) in xs.iter().zip(grads) {
            let h = 1e-4;
            let numeric = (reference_erf(f64::from(x) + h) - reference_erf(f64::from(x) - h)) / (2.0 * h);
            assert!((f64::from(g) - numeric).abs() < 1e-6, "gelu'({x}) = {g}, want {numeric}");
        }
    }

    #[test]
    fn the_backward_matches_central_differences() {
        let xs: Vec<f32> = (-300..=300).map(|i| i as f32 / 50.0).collect();
        let grads = backward(Form::Tanh, &xs, &vec![1.0; xs.len()]);
        for (&x, g) in xs.iter().zip(grads) {
            let h = 1e-4;
            let numeric = (reference(f64::from(x) + h) - reference(f64::from(x) - h)) / (2.0 * h);
            assert!((f64::from(g) - numeric).abs() < 1e-5, "gelu'({x}) = {g}, want {numeric}");
        }
    }
}
