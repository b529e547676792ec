//! Scaled dot-product attention as one burn operation on the CPU backends: [`attention_kernel`]
//! and its backward pass, as a backend extension implemented for every
//! [`SliceBackend`] (`Flex`, and `NdArray` with the `ndarray` feature) and for `Autodiff` over
//! them, as the VQ-VAE's kernels are (`occ_vqvae::cpu_kernels`). [`attention`] sends `f32` tensors
//! on those devices, with a bias outside the autodiff graph, to it, and everything else (wgpu) to
//! burn's composed operations.

use burn::backend::autodiff::NodeId;
use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::tensor::FloatTensor;
use burn::backend::{Autodiff, AutodiffBackend, Dispatch, TensorMetadata};
use burn::prelude::*;
use occ_vqvae::cpu_kernels::{SliceBackend, on_kernel_backend};

use crate::attention_kernel::{self, AttentionShape};

pub use extension::AttentionKernel;

/// The extension trait, apart because the routing the macro generates names `NdArray`, which burn
/// marks deprecated.
#[allow(deprecated)]
mod extension {
    use burn::backend::tensor::FloatTensor;
    use burn::backend::{Backend, backend_extension};

    #[backend_extension(Flex, NdArray: cfg(feature = "ndarray"), Autodiff)]
    pub trait AttentionKernel: Backend {
        /// `softmax(scale · q kᵀ) v`: `q [B, H, Sq, d]`, `k [B, H, Sk, d]`, `v [B, H, Sk, e]`.
        fn kernel_attention(
            q: FloatTensor<Self>,
            k: FloatTensor<Self>,
            v: FloatTensor<Self>,
            scale: f64,
        ) -> FloatTensor<Self>;

        /// `softmax(scale · q kᵀ + bias) v` with `bias [1 or B, 1 or H, Sq, Sk]`, a constant.
        fn kernel_biased_attention(
            q: FloatTensor<Self>,
            k: FloatTensor<Self>,
            v: FloatTensor<Self>,
            bias: FloatTensor<Self>,
            scale: f64,
        ) -> FloatTensor<Self>;
    }
}

/// The problem sizes of `q`, `k`, `v` and the bias's shape.
fn attention_shape(
    q: &[usize],
    k: &[usize],
    v: &[usize],
    bias: Option<&[usize]>,
    scale: f64,
) -> AttentionShape {
    assert!(
        q.len() == 4 && k.len() == 4 && v.len() == 4 && q[..2] == k[..2] && k[..3] == v[..3] && q[3] == k[3],
        "attention of q [B, H, Sq, d], k [B, H, Sk, d], v [B, H, Sk, e]: got {q:?}, {k:?}, {v:?}"
    );
    let bias = bias.map(|b| {
        assert!(
            b.len() == 4
                && (b[0] == 1 || b[0] == q[0])
                && (b[1] == 1 || b[1] == q[1])
                && b[2] == q[2]
                && b[3] == k[2],
            "an attention bias [1 or {}, 1 or {}, {}, {}]: got {b:?}",
            q[0],
            q[1],
            q[2],
            k[2]
        );
        [b[0], b[1]]
    });
    AttentionShape {
        batch: q[0],
        heads: q[1],
        queries: q[2],
        keys: k[2],
        depth: q[3],
        value_depth: v[3],
        bias,
        scale: scale as f32,
    }
}

/// The output `[B, H, Sq, e]` and the rows' log-sum-exp `[B, H, Sq]`.
fn forward_values<B: SliceBackend>(
    q: &FloatTensor<B>,
    k: &FloatTensor<B>,
    v: &FloatTensor<B>,
    bias: Option<&FloatTensor<B>>,
    scale: f64,
) -> (FloatTensor<B>, FloatTensor<B>, AttentionShape) {
    let bias_shape = bias.map(|b| b.shape());
    let shape = attention_shape(&q.shape(), &k.shape(), &v.shape(), bias_shape.as_deref(), scale);
    let bias_values = bias.map(|b| B::values(b));
    let (out, lse) = attention_kernel::forward(
        &shape,
        &B::values(q),
        &B::values(k),
        &B::values(v),
        bias_values.as_deref(),
    );
    let s = &shape;
    (
        B::tensor(out, [s.batch, s.heads, s.queries, s.value_depth].into()),
        B::tensor(lse, [s.batch, s.heads, s.queries].into()),
        shape,
    )
}

/// The kernel on a [`SliceBackend`] (the trait is another crate's, so one impl per backend
/// rather than a blanket one).
macro_rules! slice_backend_attention {
    ($backend:ty) => {
        impl AttentionKernel for $backend {
            fn kernel_attention(
                q: FloatTensor<Self>,
                k: FloatTensor<Self>,
                v: FloatTensor<Self>,
                scale: f64,
            ) -> FloatTensor<Self> {
                forward_values::<Self>(&q, &k, &v, None, scale).0
            }

            fn kernel_biased_attention(
                q: FloatTensor<Self>,
                k: FloatTensor<Self>,
                v: FloatTensor<Self>,
                bias: FloatTensor<Self>,
                scale: f64,
            ) -> FloatTensor<Self> {
                forward_values::<Self>(&q, &k, &v, Some(&bias), scale).0
            }
        }
    };
}

slice_backend_attention!(burn::backend::Flex);
#[cfg(feature = "ndarray")]
#[allow(deprecated)]
mod ndarray_attention {
    use super::*;
    slice_backend_attention!(burn::backend::NdArray);
}

/// What the backward pass keeps: `(q, k, v)` as checkpointed nodes, the bias, the output and its
/// log-sum-exp, the sizes.
type AttentionState<B> =
    ([NodeId; 3], Option<FloatTensor<B>>, FloatTensor<B>, FloatTensor<B>, AttentionShape);

#[derive(Debug)]
struct AttentionBackward;

impl<B: SliceBackend> Backward<B, 3> for AttentionBackward {
    type State = AttentionState<B>;

    fn backward(self, ops: Ops<Self::State, 3>, grads: &mut Gradients, checkpointer: &mut Checkpointer) {
        let dout = grads.consume::<B>(&ops.node);
        let (states, bias, out, lse, shape) = ops.state;
        let [q, k, v] = states.map(|state| checkpointer.retrieve_node_output::<FloatTensor<B>>(state));
        let bias_values = bias.as_ref().map(|b| B::values(b));
        let (dq, dk, dv) = attention_kernel::backward(
            &shape,
            (&B::values(&q), &B::values(&k), &B::values(&v), bias_values.as_deref()),
            &B::values(&out),
            &B::values(&lse),
            &B::values(&dout),
        );
        for (node, gradient, tensor) in
            ops.parents.into_iter().zip([dq, dk, dv]).zip([q, k, v]).map(|((n, g), t)| (n, g, t))
        {
            if let Some(node) = node {
                grads.register::<B>(node.id, B::tensor(gradient, tensor.shape()));
            }
        }
    }
}

/// The autodiff forward, with or without a bias (a constant).
fn tracked_attention<B: SliceBackend, C: CheckpointStrategy>(
    q: FloatTensor<Autodiff<B, C>>,
    k: FloatTensor<Autodiff<B, C>>,
    v: FloatTensor<Autodiff<B, C>>,
    bias: Option<FloatTensor<Autodiff<B, C>>>,
    scale: f64,
) -> FloatTensor<Autodiff<B, C>> {
    let bias = bias.map(Autodiff::<B, C>::inner);
    let prepared = AttentionBackward.prepare::<C>([q.node(), k.node(), v.node()]).compute_bound().stateful();
    let inner = |x: &FloatTensor<Autodiff<B, C>>| Autodiff::<B, C>::inner(x.clone());
    match prepared {
        OpsKind::Tracked(mut prep) => {
            let (out, lse, shape) =
                forward_values::<B>(&inner(&q), &inner(&k), &inner(&v), bias.as_ref(), scale);
            let nodes = [prep.checkpoint(&q), prep.checkpoint(&k), prep.checkpoint(&v)];
            prep.finish((nodes, bias, out.clone(), lse, shape), out)
        }
        OpsKind::UnTracked(prep) => {
            prep.finish(forward_values::<B>(&inner(&q), &inner(&k), &inner(&v), bias.as_ref(), scale).0)
        }
    }
}

impl<B: SliceBackend, C: CheckpointStrategy> AttentionKernel for Autodiff<B, C> {
    fn kernel_attention(
        q: FloatTensor<Self>,
        k: FloatTensor<Self>,
        v: FloatTensor<Self>,
        scale: f64,
    ) -> FloatTensor<Self> {
        tracked_attention::<B, C>(q, k, v, None, scale)
    }

    fn kernel_biased_attention(
        q: FloatTensor<Self>,
        k: FloatTensor<Self>,
        v: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        scale: f64,
    ) -> FloatTensor<Self> {
        tracked_attention::<B, C>(q, k, v, Some(bias), scale)
    }
}

/// `softmax(scale · q kᵀ + bias) v`: `q [B, H, Sq, d]`, `k [B, H, Sk, d]`, `v [B, H, Sk, e]`, an
/// additive `bias` broadcastable from `[1 or B, 1 or H, Sq, Sk]` (0 = may attend, −∞ = may not)
/// → `[B, H, Sq, e]`. On a `flex` or `ndarray` device in `f32`, with the bias outside the autodiff
/// graph, one fused kernel ([`attention_kernel`]); elsewhere burn's operations. A query row that
/// may attend to nothing gives 0 from the kernel and NaN from the composed path.
pub fn attention(q: Tensor<4>, k: Tensor<4>, v: Tensor<4>, bias: Option<Tensor<4>>, scale: f64) -> Tensor<4> {
    let mut dtypes = vec![q.dtype(), k.dtype(), v.dtype()];
    dtypes.extend(bias.as_ref().map(|b| b.dtype()));
    let fused = on_kernel_backend(q.device(), &dtypes) && !bias.as_ref().is_some_and(|b| b.is_tracked());
    if !fused {
        let scores = q.matmul(k.swap_dims(2, 3)).mul_scalar(scale);
        let scores = match bias {
            Some(bias) => scores + bias,
            None => scores,
        };
        return burn::tensor::activation::softmax(scores, 3).matmul(v);
    }
    let (q, k, v) = (q.into_dispatch(), k.into_dispatch(), v.into_dispatch());
    Tensor::from_dispatch(match bias {
        Some(bias) => {
            <Dispatch as AttentionKernel>::kernel_biased_attention(q, k, v, bias.into_dispatch(), scale)
        }
        None => <Dispatch as AttentionKernel>::kernel_attention(q, k, v, scale),
    })
}
