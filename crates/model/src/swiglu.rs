//! The gated MLP's activation, `silu(gate) · up` (Qwen3's `act_fn(gate_proj(x)) * up_proj(x)`),
//! as one burn operation on the CPU backends, forward and backward each one vectorised pass: burn
//! composes it from a logistic, two products and, backward, five more element-wise passes.
//! Other devices (wgpu) get that composition.
//!
//! `silu(g) = g σ(g)`; with `s = σ(g)`, `∂/∂g = u s (1 + g (1 − s))` and `∂/∂u = g s`.

use burn::backend::autodiff::NodeId;
use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::tensor::FloatTensor;
use burn::backend::{Autodiff, AutodiffBackend, Dispatch, TensorMetadata};
use burn::prelude::*;
use burn::tensor::activation::silu;
use multiversion::multiversion;
use occ_vqvae::cpu_kernels::{SliceBackend, on_kernel_backend};
use occ_vqvae::vector_math::sigmoid;
use rayon::prelude::*;

pub use extension::SwigluKernel;

#[allow(deprecated)]
mod extension {
    use burn::backend::tensor::FloatTensor;
    use burn::backend::{Backend, backend_extension};

    #[backend_extension(Flex, NdArray: cfg(feature = "ndarray"), Autodiff)]
    pub trait SwigluKernel: Backend {
        /// `silu(gate) · up`, element-wise, both of one shape.
        fn kernel_swiglu(gate: FloatTensor<Self>, up: FloatTensor<Self>) -> FloatTensor<Self>;
    }
}

/// Values per parallel task: below this one thread does it all.
const CHUNK: usize = 16 * 1024;

/// One chunk of the forward.
#[multiversion(targets("x86_64+avx512f+avx512bw+avx512vl+avx2+fma", "x86_64+avx2+fma"))]
fn forward_chunk(gate: &[f32], up: &[f32], out: &mut [f32]) {
    for ((o, &g), &u) in out.iter_mut().zip(gate).zip(up) {
        *o = g * sigmoid(g) * u;
    }
}

/// One chunk of the backward: the gradients of `gate` and `up`.
#[multiversion(targets("x86_64+avx512f+avx512bw+avx512vl+avx2+fma", "x86_64+avx2+fma"))]
fn backward_chunk(gate: &[f32], up: &[f32], dy: &[f32], d_gate: &mut [f32], d_up: &mut [f32]) {
    for i in 0..dy.len() {
        let (g, s) = (gate[i], sigmoid(gate[i]));
        d_gate[i] = dy[i] * up[i] * s * (1.0 + g * (1.0 - s));
        d_up[i] = dy[i] * g * s;
    }
}

/// `silu(gate) · up` of each element, chunks in parallel.
pub fn forward(gate: &[f32], up: &[f32]) -> Vec<f32> {
    let mut out = vec![0.0; gate.len()];
    out.par_chunks_mut(CHUNK)
        .zip(gate.par_chunks(CHUNK).zip(up.par_chunks(CHUNK)))
        .for_each(|(out, (gate, up))| forward_chunk(gate, up, out));
    out
}

/// The gradients of `gate` and `up` for the output's `dy`, chunks in parallel.
pub fn backward(gate: &[f32], up: &[f32], dy: &[f32]) -> (Vec<f32>, Vec<f32>) {
    let (mut d_gate, mut d_up) = (vec![0.0; gate.len()], vec![0.0; gate.len()]);
    d_gate
        .par_chunks_mut(CHUNK)
        .zip(d_up.par_chunks_mut(CHUNK))
        .zip(gate.par_chunks(CHUNK).zip(up.par_chunks(CHUNK)).zip(dy.par_chunks(CHUNK)))
        .for_each(|((d_gate, d_up), ((gate, up), dy))| backward_chunk(gate, up, dy, d_gate, d_up));
    (d_gate, d_up)
}

macro_rules! slice_backend_swiglu {
    ($backend:ty) => {
        impl SwigluKernel for $backend {
            fn kernel_swiglu(gate: FloatTensor<Self>, up: FloatTensor<Self>) -> FloatTensor<Self> {
                type S = $backend;
                let shape = gate.shape();
                <S as SliceBackend>::tensor(
                    forward(&<S as SliceBackend>::values(&gate), &<S as SliceBackend>::values(&up)),
                    shape,
                )
            }
        }
    };
}

slice_backend_swiglu!(burn::backend::Flex);
#[cfg(feature = "ndarray")]
#[allow(deprecated)]
mod ndarray_swiglu {
    use super::*;
    slice_backend_swiglu!(burn::backend::NdArray);
}

#[derive(Debug)]
struct SwigluBackward;

impl<B: SliceBackend> Backward<B, 2> for SwigluBackward {
    /// `gate` and `up`, checkpointed.
    type State = (NodeId, NodeId);

    fn backward(self, ops: Ops<Self::State, 2>, grads: &mut Gradients, checkpointer: &mut Checkpointer) {
        let dy = grads.consume::<B>(&ops.node);
        let gate = checkpointer.retrieve_node_output::<FloatTensor<B>>(ops.state.0);
        let up = checkpointer.retrieve_node_output::<FloatTensor<B>>(ops.state.1);
        let shape = gate.shape();
        let (d_gate, d_up) = backward(&B::values(&gate), &B::values(&up), &B::values(&dy));
        let [gate_node, up_node] = ops.parents;
        if let Some(node) = gate_node {
            grads.register::<B>(node.id, B::tensor(d_gate, shape.clone()));
        }
        if let Some(node) = up_node {
            grads.register::<B>(node.id, B::tensor(d_up, shape));
        }
    }
}

impl<B: SliceBackend + SwigluKernel, C: CheckpointStrategy> SwigluKernel for Autodiff<B, C> {
    fn kernel_swiglu(gate: FloatTensor<Self>, up: FloatTensor<Self>) -> FloatTensor<Self> {
        match SwigluBackward.prepare::<C>([gate.node(), up.node()]).compute_bound().stateful() {
            OpsKind::Tracked(mut prep) => {
                let state = (prep.checkpoint(&gate), prep.checkpoint(&up));
                prep.finish(state, B::kernel_swiglu(Self::inner(gate), Self::inner(up)))
            }
            OpsKind::UnTracked(prep) => prep.finish(B::kernel_swiglu(Self::inner(gate), Self::inner(up))),
        }
    }
}

/// `silu(gate) · up` (`gate` and `up` of one shape): one kernel on a `flex` or `ndarray` device
/// in `f32`, burn's composition elsewhere.
pub fn swiglu<const D: usize>(gate: Tensor<D>, up: Tensor<D>) -> Tensor<D> {
    if gate.dims() != up.dims() || !on_kernel_backend(gate.device(), &[gate.dtype(), up.dtype()]) {
        return silu(gate) * up;
    }
    Tensor::from_dispatch(<Dispatch as SwigluKernel>::kernel_swiglu(gate.into_dispatch(), up.into_dispatch()))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `silu(g) u` in `f64`.
    fn reference(g: f64, u: f64) -> f64 {
        g / (1.0 + (-g).exp()) * u
    }

    fn inputs() -> (Vec<f32>, Vec<f32>) {
        // Several parallel chunks; gates from −12 to 12, both tails.
        let n = 3 * CHUNK + 5;
        let gate = (0..n).map(|i| -12.0 + 24.0 * i as f32 / n as f32).collect();
        let up = (0..n).map(|i| ((i * 37) % 101) as f32 / 25.0 - 2.0).collect();
        (gate, up)
    }

    #[test]
    fn the_forward_is_within_1e_6_of_the_double_precision_value() {
        let (gate, up) = inputs();
        for ((&g, &u), y) in gate.iter().zip(&up).zip(forward(&gate, &up)) {
            let want = reference(f64::from(g), f64::from(u));
            assert!(
                (f64::from(y) - want).abs() <= 1e-6 * want.abs() + 1e-12,
                "silu({g}) · {u} = {y}, want {want}"
            );
        }
    }

    #[test]
    fn the_backward_matches_central_differences() {
        let (gate, up) = inputs();
        let (d_gate, d_up) = backward(&gate, &up, &vec![1.0; gate.len()]);
        let h = 1e-4;
        for i in (0..gate.len()).step_by(97) {
            let (g, u) = (f64::from(gate[i]), f64::from(up[i]));
            let dg = (reference(g + h, u) - reference(g - h, u)) / (2.0 * h);
            let du = (reference(g, u + h) - reference(g, u - h)) / (2.0 * h);
            assert!(
                (f64::from(d_gate[i]) - dg).abs() < 1e-5,
                "∂/∂g at ({g}, {u}): {} against {dg}",
                d_gate[i]
            );
            assert!((f64::from(d_up[i]) - du).abs() < 1e-5, "∂/∂u at ({g}, {u}): {} against {du}", d_up[i]);
        }
    }
}
