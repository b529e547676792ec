//! The project's CPU kernels ([`conv_kernel`], [`norm_kernel`], [`loss_kernel`]) as burn
//! operations on the CPU backends, each with its own backward pass: a backend extension
//! (`burn::backend::backend_extension`) implemented for every [`SliceBackend`] (`Flex`, and
//! `NdArray` with this crate's `ndarray` feature) and for `Autodiff` over them. [`conv2d`],
//! [`norm_silu`] and [`occupancy_loss`] send `f32` tensors on those devices to them and everything
//! else (wgpu) to burn's own operations.

use std::borrow::Cow;

use burn::backend::autodiff::NodeId;
use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::flex::FlexTensor;
use burn::backend::tensor::FloatTensor;
use burn::backend::{Autodiff, AutodiffBackend, Backend, Dispatch, Flex, TensorMetadata};
use burn::prelude::*;
use burn::tensor::module;
use burn::tensor::ops::ConvOptions;
use burn::tensor::{DType, TensorData};

use crate::conv_kernel::{self, ConvGeometry};
use crate::loss_kernel;
use crate::norm_kernel::{self, NormShape};

/// A CPU backend whose `f32` tensors the kernels read and write as slices in row-major order.
pub trait SliceBackend: Backend {
    /// An `f32` tensor's values, borrowed when the tensor is contiguous, copied otherwise.
    fn values(tensor: &FloatTensor<Self>) -> Cow<'_, [f32]>;

    /// A tensor of `values`.
    fn tensor(values: Vec<f32>, shape: Shape) -> FloatTensor<Self>;
}

impl SliceBackend for Flex {
    fn values(tensor: &FlexTensor) -> Cow<'_, [f32]> {
        match tensor.as_slice::<f32>() {
            Some(values) => Cow::Borrowed(values),
            None => Cow::Owned(tensor.to_contiguous().as_slice::<f32>().expect("an f32 tensor").to_vec()),
        }
    }

    fn tensor(values: Vec<f32>, shape: Shape) -> FlexTensor {
        FlexTensor::from_data(TensorData::new(values, shape))
    }
}

/// burn's ndarray backend (deprecated in favour of flex, still run by CI and by users).
#[cfg(feature = "ndarray")]
#[allow(deprecated)]
mod ndarray_slices {
    use std::borrow::Cow;

    use burn::backend::ndarray::NdArrayTensor;
    use burn::backend::{NdArray, TensorMetadata};
    use burn::prelude::Shape;
    use burn::tensor::TensorData;

    use super::SliceBackend;

    impl SliceBackend for NdArray {
        fn values(tensor: &NdArrayTensor) -> Cow<'_, [f32]> {
            let NdArrayTensor::F32(storage) = tensor else {
                panic!("an f32 tensor, got {:?}", tensor.dtype())
            };
            let view = storage.view();
            match view.to_slice() {
                Some(values) => Cow::Borrowed(values),
                None => Cow::Owned(view.iter().copied().collect()),
            }
        }

        fn tensor(values: Vec<f32>, shape: Shape) -> NdArrayTensor {
            NdArrayTensor::from_data(TensorData::new(values, shape))
        }
    }
}

pub use extension::CpuKernels;

/// The extension trait, apart because the routing the macro generates names `NdArray`, which burn
/// marks deprecated.
#[allow(deprecated)]
mod extension {
    use burn::backend::tensor::FloatTensor;
    use burn::backend::{Backend, backend_extension};

    #[backend_extension(Flex, NdArray: cfg(feature = "ndarray"), Autodiff)]
    pub trait CpuKernels: Backend {
        /// A square-kernel convolution with a bias: `x [B, C_in, H, W]`, `weight [C_out, C_in, k, k]`,
        /// `bias [C_out]`, stride and zero padding the same along both axes.
        fn kernel_conv2d(
            x: FloatTensor<Self>,
            weight: FloatTensor<Self>,
            bias: FloatTensor<Self>,
            stride: usize,
            padding: usize,
        ) -> FloatTensor<Self>;

        /// `silu(group_norm(x))` with `groups` groups, `ε = epsilon`: `x [B, C, H, W]`, `gamma` and
        /// `beta` `[C]`.
        fn kernel_norm_silu(
            x: FloatTensor<Self>,
            gamma: FloatTensor<Self>,
            beta: FloatTensor<Self>,
            groups: usize,
            epsilon: f64,
        ) -> FloatTensor<Self>;

        /// An occupancy loss of `logits [N, P]` against 0/1 `labels [N, P]`, `[1]`; `loss` is an
        /// [`OccupancyLoss`]'s code.
        fn kernel_occupancy_loss(
            logits: FloatTensor<Self>,
            labels: FloatTensor<Self>,
            loss: usize,
        ) -> FloatTensor<Self>;
    }
}

/// The losses of [`loss_kernel`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OccupancyLoss {
    /// Binary cross-entropy with logits, the mean over every element.
    Bce,
    /// The flat binary Lovász hinge of each row, the mean over rows.
    LovaszRows,
}

impl OccupancyLoss {
    /// The number the backend extension carries (its methods take plain arguments).
    fn code(self) -> usize {
        self as usize
    }

    fn from_code(code: usize) -> Self {
        [Self::Bce, Self::LovaszRows][code]
    }

    /// The loss of `logits [N, P]` against `labels` and its gradient with respect to the logits.
    fn value_and_gradient(self, logits: &[f32], labels: &[f32], rows: usize) -> (f32, Vec<f32>) {
        match self {
            Self::Bce => loss_kernel::bce_with_logits(logits, labels),
            Self::LovaszRows => loss_kernel::lovasz_hinge_rows(logits, labels, rows),
        }
    }
}

/// An occupancy loss of `logits` against `labels` (`[N, P]`) and its gradient `[N, P]`.
fn occupancy_loss_kernel<B: SliceBackend>(
    logits: FloatTensor<B>,
    labels: FloatTensor<B>,
    loss: usize,
) -> (FloatTensor<B>, FloatTensor<B>) {
    let shape = logits.shape();
    assert!(shape.len() == 2 && labels.shape() == shape, "logits and labels [N, P] of one shape");
    let (value, gradient) =
        OccupancyLoss::from_code(loss).value_and_gradient(&B::values(&logits), &B::values(&labels), shape[0]);
    (B::tensor(vec![value], [1].into()), B::tensor(gradient, shape))
}

/// The geometry and batch size of a convolution of `x` by `weight`.
fn geometry(x: &[usize], weight: &[usize], stride: usize, padding: usize) -> (ConvGeometry, usize) {
    assert!(
        x.len() == 4 && weight.len() == 4 && weight[1] == x[1] && weight[2] == weight[3],
        "a square kernel [C_out, C_in, k, k] over x [B, C_in, H, W]: got weight {weight:?}, x {x:?}"
    );
    let geometry = ConvGeometry {
        channels_in: x[1],
        channels_out: weight[0],
        input: [x[2], x[3]],
        kernel: weight[2],
        stride,
        padding,
    };
    (geometry, x[0])
}

impl<B: SliceBackend> CpuKernels for B {
    fn kernel_conv2d(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        stride: usize,
        padding: usize,
    ) -> FloatTensor<Self> {
        let (geometry, batch) = geometry(&x.shape(), &weight.shape(), stride, padding);
        let [height, width] = geometry.output().expect("a convolution with an output");
        let out =
            conv_kernel::forward(&geometry, batch, &B::values(&x), &B::values(&weight), &B::values(&bias));
        B::tensor(out, [batch, geometry.channels_out, height, width].into())
    }

    fn kernel_norm_silu(
        x: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        beta: FloatTensor<Self>,
        groups: usize,
        epsilon: f64,
    ) -> FloatTensor<Self> {
        let shape = norm_shape(&x.shape(), groups, epsilon);
        let y = norm_kernel::forward(&shape, &B::values(&x), &B::values(&gamma), &B::values(&beta));
        B::tensor(y, x.shape())
    }

    fn kernel_occupancy_loss(
        logits: FloatTensor<Self>,
        labels: FloatTensor<Self>,
        loss: usize,
    ) -> FloatTensor<Self> {
        occupancy_loss_kernel::<B>(logits, labels, loss).0
    }
}

/// The layout of a normalisation of `x [B, C, H, W]`.
fn norm_shape(x: &[usize], groups: usize, epsilon: f64) -> NormShape {
    assert_eq!(x.len(), 4, "x is [B, C, H, W], got {x:?}");
    NormShape { batch: x[0], channels: x[1], plane: x[2] * x[3], groups, epsilon }
}

/// The backward step: `(x, weight)` as checkpointed nodes, stride, padding.
#[derive(Debug)]
struct KernelConvBackward;

impl<B: SliceBackend> Backward<B, 3> for KernelConvBackward {
    type State = (NodeId, NodeId, usize, usize);

    fn backward(self, ops: Ops<Self::State, 3>, grads: &mut Gradients, checkpointer: &mut Checkpointer) {
        let [node_x, node_weight, node_bias] = ops.parents;
        let dy = grads.consume::<B>(&ops.node);
        let (x_state, weight_state, stride, padding) = ops.state;
        let x = checkpointer.retrieve_node_output::<FloatTensor<B>>(x_state);
        let weight = checkpointer.retrieve_node_output::<FloatTensor<B>>(weight_state);
        let (x_shape, weight_shape) = (x.shape(), weight.shape());
        let (geometry, batch) = geometry(&x_shape, &weight_shape, stride, padding);
        let (dx, dweight, dbias) = conv_kernel::backward(
            &geometry,
            batch,
            &B::values(&x),
            &B::values(&weight),
            &B::values(&dy),
            node_x.is_some(),
        );
        if let (Some(node), Some(dx)) = (node_x, dx) {
            grads.register::<B>(node.id, B::tensor(dx, x_shape));
        }
        if let Some(node) = node_weight {
            grads.register::<B>(node.id, B::tensor(dweight, weight_shape));
        }
        if let Some(node) = node_bias {
            grads.register::<B>(node.id, B::tensor(dbias, [geometry.channels_out].into()));
        }
    }
}

impl<B: SliceBackend, C: CheckpointStrategy> CpuKernels for Autodiff<B, C> {
    fn kernel_conv2d(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        stride: usize,
        padding: usize,
    ) -> FloatTensor<Self> {
        let prepared = KernelConvBackward
            .prepare::<C>([x.node(), weight.node(), bias.node()])
            .compute_bound()
            .stateful();
        let forward = |x, weight, bias| {
            B::kernel_conv2d(Self::inner(x), Self::inner(weight), Self::inner(bias), stride, padding)
        };
        match prepared {
            OpsKind::Tracked(mut prep) => {
                let state = (prep.checkpoint(&x), prep.checkpoint(&weight), stride, padding);
                prep.finish(state, forward(x, weight, bias))
            }
            OpsKind::UnTracked(prep) => prep.finish(forward(x, weight, bias)),
        }
    }

    fn kernel_norm_silu(
        x: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        beta: FloatTensor<Self>,
        groups: usize,
        epsilon: f64,
    ) -> FloatTensor<Self> {
        let prepared =
            NormSiluBackward.prepare::<C>([x.node(), gamma.node(), beta.node()]).compute_bound().stateful();
        let forward = |x, gamma, beta| {
            B::kernel_norm_silu(Self::inner(x), Self::inner(gamma), Self::inner(beta), groups, epsilon)
        };
        match prepared {
            OpsKind::Tracked(mut prep) => {
                let state =
                    ([prep.checkpoint(&x), prep.checkpoint(&gamma), prep.checkpoint(&beta)], groups, epsilon);
                prep.finish(state, forward(x, gamma, beta))
            }
            OpsKind::UnTracked(prep) => prep.finish(forward(x, gamma, beta)),
        }
    }

    fn kernel_occupancy_loss(
        logits: FloatTensor<Self>,
        labels: FloatTensor<Self>,
        loss: usize,
    ) -> FloatTensor<Self> {
        let labels = Self::inner(labels);
        match OccupancyLossBackward.prepare::<C>([logits.node()]).compute_bound().stateful() {
            OpsKind::Tracked(prep) => {
                let (value, gradient) = occupancy_loss_kernel::<B>(Self::inner(logits), labels, loss);
                prep.finish(gradient, value)
            }
            OpsKind::UnTracked(prep) => {
                prep.finish(B::kernel_occupancy_loss(Self::inner(logits), labels, loss))
            }
        }
    }
}

/// The backward step of an occupancy loss: its gradient, computed with the value.
#[derive(Debug)]
struct OccupancyLossBackward;

impl<B: SliceBackend> Backward<B, 1> for OccupancyLossBackward {
    type State = FloatTensor<B>;

    fn backward(self, ops: Ops<Self::State, 1>, grads: &mut Gradients, _: &mut Checkpointer) {
        let upstream = grads.consume::<B>(&ops.node);
        let [Some(node)] = ops.parents else { return };
        let scale = B::values(&upstream)[0];
        let scaled = B::values(&ops.state).iter().map(|g| g * scale).collect();
        grads.register::<B>(node.id, B::tensor(scaled, ops.state.shape()));
    }
}

/// The backward step of `norm_silu`: `(x, γ, β)` as checkpointed nodes, groups, `ε`.
#[derive(Debug)]
struct NormSiluBackward;

impl<B: SliceBackend> Backward<B, 3> for NormSiluBackward {
    type State = ([NodeId; 3], usize, f64);

    fn backward(self, ops: Ops<Self::State, 3>, grads: &mut Gradients, checkpointer: &mut Checkpointer) {
        let [node_x, node_gamma, node_beta] = ops.parents;
        let dy = grads.consume::<B>(&ops.node);
        let (states, groups, epsilon) = ops.state;
        let [x, gamma, beta] = states.map(|state| checkpointer.retrieve_node_output::<FloatTensor<B>>(state));
        let (x_shape, channels) = (x.shape(), gamma.shape());
        let shape = norm_shape(&x_shape, groups, epsilon);
        let (dx, dgamma, dbeta) = norm_kernel::backward(
            &shape,
            &B::values(&x),
            &B::values(&gamma),
            &B::values(&beta),
            &B::values(&dy),
        );
        for (node, gradient, shape) in
            [(node_x, dx, x_shape), (node_gamma, dgamma, channels.clone()), (node_beta, dbeta, channels)]
        {
            if let Some(node) = node {
                grads.register::<B>(node.id, B::tensor(gradient, shape));
            }
        }
    }
}

/// Whether the tensors lie on a device of a [`SliceBackend`] (`device`) and are all `f32`, where
/// the kernels run.
pub fn on_kernel_backend(device: Device, dtypes: &[DType]) -> bool {
    let inner = device.inner();
    #[cfg(feature = "ndarray")]
    #[allow(deprecated)]
    let on_ndarray = inner == Device::ndarray();
    #[cfg(not(feature = "ndarray"))]
    let on_ndarray = false;
    (inner == Device::flex() || on_ndarray) && dtypes.iter().all(|&dtype| dtype == DType::F32)
}

/// `conv2d(x, weight) + bias` with stride and zero padding `[s, s]`, `[p, p]`: `x [B, C_in, H, W]`,
/// `weight [C_out, C_in, k, k]`, `bias [C_out]` → `[B, C_out, H_out, W_out]`. On a `flex` or `ndarray` device in
/// `f32` it runs [`conv_kernel`] (and its backward pass); elsewhere burn's `conv2d`.
pub fn conv2d(x: Tensor<4>, weight: Tensor<4>, bias: Tensor<1>, stride: usize, padding: usize) -> Tensor<4> {
    if !on_kernel_backend(x.device(), &[x.dtype(), weight.dtype(), bias.dtype()]) {
        let options = ConvOptions::new([stride, stride], [padding, padding], [1, 1], 1);
        return module::conv2d(x, weight, Some(bias), options);
    }
    Tensor::from_dispatch(<Dispatch as CpuKernels>::kernel_conv2d(
        x.into_dispatch(),
        weight.into_dispatch(),
        bias.into_dispatch(),
        stride,
        padding,
    ))
}

/// `silu(norm(x))` for a group normalisation whose per-channel `gamma`, `beta` and `ε` are given,
/// `x [B, C, H, W]`: on a `flex` or `ndarray` device in `f32` [`norm_kernel`] (and its backward pass), elsewhere
/// `composed`, the same function in burn's operations.
pub fn norm_silu(
    x: Tensor<4>,
    gamma: Tensor<1>,
    beta: Tensor<1>,
    groups: usize,
    epsilon: f64,
    composed: impl FnOnce(Tensor<4>) -> Tensor<4>,
) -> Tensor<4> {
    if !on_kernel_backend(x.device(), &[x.dtype(), gamma.dtype(), beta.dtype()]) {
        return composed(x);
    }
    Tensor::from_dispatch(<Dispatch as CpuKernels>::kernel_norm_silu(
        x.into_dispatch(),
        gamma.into_dispatch(),
        beta.into_dispatch(),
        groups,
        epsilon,
    ))
}

/// `loss` of `logits [N, P]` against 0/1 `labels [N, P]` (`N, P > 0`), `[1]`: on a `flex` or `ndarray` device
/// in `f32`, with labels outside the autodiff graph, [`loss_kernel`] (the gradient computed with the
/// value); elsewhere `composed`, the same loss in burn's operations.
pub fn occupancy_loss(
    logits: Tensor<2>,
    labels: Tensor<2>,
    loss: OccupancyLoss,
    composed: impl FnOnce(Tensor<2>, Tensor<2>) -> Tensor<1>,
) -> Tensor<1> {
    if !on_kernel_backend(logits.device(), &[logits.dtype(), labels.dtype()]) || labels.is_tracked() {
        return composed(logits, labels);
    }
    Tensor::from_dispatch(<Dispatch as CpuKernels>::kernel_occupancy_loss(
        logits.into_dispatch(),
        labels.into_dispatch(),
        loss.code(),
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_kernels_run_on_the_cpu_backends_in_f32_only() {
        let (f32s, mixed) = ([DType::F32, DType::F32], [DType::F32, DType::F16]);
        assert!(on_kernel_backend(Device::flex(), &f32s));
        assert!(on_kernel_backend(Device::flex().autodiff(), &f32s));
        assert!(!on_kernel_backend(Device::flex(), &mixed));
        #[cfg(feature = "ndarray")]
        #[allow(deprecated)]
        let ndarray = Device::ndarray().autodiff();
        #[cfg(feature = "ndarray")]
        assert!(on_kernel_backend(ndarray, &f32s));
    }
}
