//! [`conv_kernel`] as a burn operation on the `flex` backend, with its own backward pass: a
//! backend extension (`burn::backend::backend_extension`) implemented for `Flex` and
//! `Autodiff<Flex>`. [`conv2d`] sends `f32` tensors on a `flex` device to it and everything else
//! to burn's `conv2d`.

use burn::backend::autodiff::NodeId;
use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::flex::FlexTensor;
use burn::backend::tensor::FloatTensor;
use burn::backend::{Autodiff, AutodiffBackend, Backend, Dispatch, Flex, TensorMetadata, backend_extension};
use burn::prelude::*;
use burn::tensor::module;
use burn::tensor::ops::ConvOptions;
use burn::tensor::{DType, TensorData};

use crate::conv_kernel::{self, ConvGeometry};

/// A square-kernel convolution with a bias: `x [B, C_in, H, W]`, `weight [C_out, C_in, k, k]`,
/// `bias [C_out]`, stride and zero padding the same along both axes.
#[backend_extension(Flex, Autodiff)]
pub trait KernelConv: Backend {
    fn kernel_conv2d(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        stride: usize,
        padding: usize,
    ) -> FloatTensor<Self>;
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

/// `tensor` as a contiguous `f32` tensor, copied only when it is not one already (the callers
/// only pass `f32` tensors).
fn contiguous(tensor: FlexTensor) -> FlexTensor {
    if tensor.as_slice::<f32>().is_some() { tensor } else { tensor.to_contiguous() }
}

fn values(tensor: &FlexTensor) -> &[f32] {
    tensor.as_slice::<f32>().expect("a contiguous f32 tensor")
}

fn flex_tensor(values: Vec<f32>, shape: impl Into<Shape>) -> FlexTensor {
    FlexTensor::from_data(TensorData::new(values, shape.into()))
}

impl KernelConv for Flex {
    fn kernel_conv2d(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        stride: usize,
        padding: usize,
    ) -> FloatTensor<Self> {
        let (x, weight, bias) = (contiguous(x), contiguous(weight), contiguous(bias));
        let (geometry, batch) = geometry(&x.shape(), &weight.shape(), stride, padding);
        let [height, width] = geometry.output().expect("a convolution with an output");
        let out = conv_kernel::forward(&geometry, batch, values(&x), values(&weight), values(&bias));
        flex_tensor(out, [batch, geometry.channels_out, height, width])
    }
}

/// The backward step: `(x, weight)` as checkpointed nodes, stride, padding.
#[derive(Debug)]
struct KernelConvBackward;

impl Backward<Flex, 3> for KernelConvBackward {
    type State = (NodeId, NodeId, usize, usize);

    fn backward(self, ops: Ops<Self::State, 3>, grads: &mut Gradients, checkpointer: &mut Checkpointer) {
        let [node_x, node_weight, node_bias] = ops.parents;
        let dy = contiguous(grads.consume::<Flex>(&ops.node));
        let (x_state, weight_state, stride, padding) = ops.state;
        let x = contiguous(checkpointer.retrieve_node_output::<FlexTensor>(x_state));
        let weight = contiguous(checkpointer.retrieve_node_output::<FlexTensor>(weight_state));
        let (x_shape, weight_shape) = (x.shape(), weight.shape());
        let (geometry, batch) = geometry(&x_shape, &weight_shape, stride, padding);
        let (dx, dweight, dbias) = conv_kernel::backward(
            &geometry,
            batch,
            values(&x),
            values(&weight),
            values(&dy),
            node_x.is_some(),
        );
        if let (Some(node), Some(dx)) = (node_x, dx) {
            grads.register::<Flex>(node.id, flex_tensor(dx, x_shape));
        }
        if let Some(node) = node_weight {
            grads.register::<Flex>(node.id, flex_tensor(dweight, weight_shape));
        }
        if let Some(node) = node_bias {
            grads.register::<Flex>(node.id, flex_tensor(dbias, [geometry.channels_out]));
        }
    }
}

impl<C: CheckpointStrategy> KernelConv for Autodiff<Flex, C> {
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
            Flex::kernel_conv2d(Self::inner(x), Self::inner(weight), Self::inner(bias), stride, padding)
        };
        match prepared {
            OpsKind::Tracked(mut prep) => {
                let state = (prep.checkpoint(&x), prep.checkpoint(&weight), stride, padding);
                prep.finish(state, forward(x, weight, bias))
            }
            OpsKind::UnTracked(prep) => prep.finish(forward(x, weight, bias)),
        }
    }
}

/// `conv2d(x, weight) + bias` with stride and zero padding `[s, s]`, `[p, p]`: `x [B, C_in, H, W]`,
/// `weight [C_out, C_in, k, k]`, `bias [C_out]` → `[B, C_out, H_out, W_out]`. On a `flex` device in
/// `f32` it runs [`conv_kernel`] (and its backward pass); elsewhere burn's `conv2d`.
pub fn conv2d(x: Tensor<4>, weight: Tensor<4>, bias: Tensor<1>, stride: usize, padding: usize) -> Tensor<4> {
    let on_flex =
        x.device().inner() == Device::flex() && [x.dtype(), weight.dtype(), bias.dtype()] == [DType::F32; 3];
    if !on_flex {
        let options = ConvOptions::new([stride, stride], [padding, padding], [1, 1], 1);
        return module::conv2d(x, weight, Some(bias), options);
    }
    Tensor::from_dispatch(<Dispatch as KernelConv>::kernel_conv2d(
        x.into_dispatch(),
        weight.into_dispatch(),
        bias.into_dispatch(),
        stride,
        padding,
    ))
}
