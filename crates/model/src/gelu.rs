//! GELU with the tanh approximation (`gelu_pytorch_tanh`, the Qwen3-VL vision MLP's activation)
//! as one burn operation on the CPU backends, forward and backward each one vectorised pass:
//! burn composes it from six operations whose `tanh` and `powf` run one libm call per element.
//! Other devices (wgpu) get burn's `gelu_approximate`.
//!
//! `gelu(x) = ½ x (1 + tanh u) = x σ(2u)`, `u = √(2/π) (x + 0.044715 x³)`, computed through the
//! logistic `σ` so that neither tail cancels.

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
use occ_vqvae::vector_math::exp;

pub use extension::GeluKernel;

#[allow(deprecated)]
mod extension {
    use burn::backend::tensor::FloatTensor;
    use burn::backend::{Backend, backend_extension};

    #[backend_extension(Flex, NdArray: cfg(feature = "ndarray"), Autodiff)]
    pub trait GeluKernel: Backend {
        /// `gelu_pytorch_tanh`, element-wise.
        fn kernel_gelu_tanh(x: FloatTensor<Self>) -> FloatTensor<Self>;
    }
}

const SQRT_2_OVER_PI: f32 = 0.797_884_6;
const CUBIC: f32 = 0.044_715;

/// `σ(2u) = (1 + tanh u) / 2`, `u` of `x`, as `1 / (1 + e^(−2u))`: no cancellation where
/// `tanh u` nears −1.
#[inline(always)]
fn half_one_plus_tanh(x: f32) -> f32 {
    1.0 / (1.0 + exp(-2.0 * SQRT_2_OVER_PI * (x + CUBIC * x * x * x)))
}

/// `gelu_pytorch_tanh` of each element, `x σ(2u)`.
#[multiversion(targets("x86_64+avx512f+avx512bw+avx512vl+avx2+fma", "x86_64+avx2+fma"))]
pub fn forward(x: &[f32]) -> Vec<f32> {
    x.iter().map(|&x| x * half_one_plus_tanh(x)).collect()
}

/// `dy · gelu'(x)` of each element, `gelu'(x) = s + 2 x s (1 − s) u'(x)` with `s = σ(2u)`.
#[multiversion(targets("x86_64+avx512f+avx512bw+avx512vl+avx2+fma", "x86_64+avx2+fma"))]
pub fn backward(x: &[f32], dy: &[f32]) -> Vec<f32> {
    x.iter()
        .zip(dy)
        .map(|(&x, &g)| {
            let s = half_one_plus_tanh(x);
            let du = SQRT_2_OVER_PI * (1.0 + 3.0 * CUBIC * x * x);
            g * (s + 2.0 * x * s * (1.0 - s) * du)
        })
        .collect()
}

macro_rules! slice_backend_gelu {
    ($backend:ty) => {
        impl GeluKernel for $backend {
            fn kernel_gelu_tanh(x: FloatTensor<Self>) -> FloatTensor<Self> {
                let shape = x.shape();
                <$backend as SliceBackend>::tensor(forward(&<$backend as SliceBackend>::values(&x)), shape)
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

#[derive(Debug)]
struct GeluBackward;

impl<B: SliceBackend> Backward<B, 1> for GeluBackward {
    type State = NodeId;

    fn backward(self, ops: Ops<Self::State, 1>, grads: &mut Gradients, checkpointer: &mut Checkpointer) {
        let dy = grads.consume::<B>(&ops.node);
        let x = checkpointer.retrieve_node_output::<FloatTensor<B>>(ops.state);
        if let [Some(node)] = ops.parents {
            grads.register::<B>(node.id, B::tensor(backward(&B::values(&x), &B::values(&dy)), x.shape()));
        }
    }
}

impl<B: SliceBackend + GeluKernel, C: CheckpointStrategy> GeluKernel for Autodiff<B, C> {
    fn kernel_gelu_tanh(x: FloatTensor<Self>) -> FloatTensor<Self> {
        match GeluBackward.prepare::<C>([x.node()]).compute_bound().stateful() {
            OpsKind::Tracked(mut prep) => {
                let state = prep.checkpoint(&x);
                prep.finish(state, B::kernel_gelu_tanh(Self::inner(x)))
            }
            OpsKind::UnTracked(prep) => prep.finish(B::kernel_gelu_tanh(Self::inner(x))),
        }
    }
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
        for (&x, y) in xs.iter().zip(forward(&xs)) {
            let want = reference(f64::from(x));
            assert!((f64::from(y) - want).abs() <= 1e-6 * want.abs() + 1e-9, "gelu({x}) = {y}, want {want}");
        }
    }

    #[test]
    fn the_backward_matches_central_differences() {
        let xs: Vec<f32> = (-300..=300).map(|i| i as f32 / 50.0).collect();
        let grads = backward(&xs, &vec![1.0; xs.len()]);
        for (&x, g) in xs.iter().zip(grads) {
            let h = 1e-4;
            let numeric = (reference(f64::from(x) + h) - reference(f64::from(x) - h)) / (2.0 * h);
            assert!((f64::from(g) - numeric).abs() < 1e-5, "gelu'({x}) = {g}, want {numeric}");
        }
    }
}
