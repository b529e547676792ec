//! The model's own layers against burn's: `Conv` against `Conv2d` and `Norm` against `GroupNorm`,
//! forward values and every gradient (input, weight, bias / γ, β), on odd sizes, on flex and on
//! ndarray (both run the project's kernels). (On wgpu `Conv` is burn's `conv2d`; CI's wgpu test
//! compares a whole VQ-VAE step on both.)

use burn::module::Param;
use burn::nn::conv::Conv2d;
use burn::nn::{GroupNorm, PaddingConfig2d};
use burn::prelude::*;
use burn::tensor::{Distribution, Gradients, activation};
use occ_vqvae::conv::ConvConfig;
use occ_vqvae::norm::NormConfig;

/// The autodiff devices the kernels run on: flex, and ndarray where this build has it.
fn devices() -> Vec<Device> {
    #[allow(unused_mut)]
    let mut devices = vec![Device::flex().autodiff()];
    #[cfg(feature = "ndarray")]
    #[allow(deprecated)]
    devices.push(Device::ndarray().autodiff());
    devices
}

fn values<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().convert::<f32>().try_to_vec::<f32>().unwrap()
}

/// `max |a − b| / max(1, max |b|)`.
fn assert_close<const D: usize>(what: &str, a: Tensor<D>, b: Tensor<D>, tolerance: f32) {
    assert_eq!(a.dims(), b.dims(), "{what}: shapes");
    let (a, b) = (values(a), values(b));
    let scale = b.iter().fold(1.0f32, |m, v| m.max(v.abs()));
    let error = a.iter().zip(&b).fold(0.0f32, |m, (x, y)| m.max((x - y).abs()));
    assert!(error <= tolerance * scale, "{what}: max difference {error} (scale {scale})");
}

/// `Σ y ⊙ r` for a fixed `r` of `y`'s shape, so every output element gets its own gradient.
fn weighted_sum(y: Tensor<4>, r: &Tensor<4>) -> Tensor<1> {
    (y * r.clone()).sum()
}

/// Checks `ours` against `reference` on `x`: the forward values and `∂x` of `Σ y ⊙ r` (a random
/// `r`), to a relative 1e-5. Returns both backward passes' gradients, ours first, for the
/// parameters' checks.
fn compare_forward_and_input_gradient(
    what: &str,
    x: Tensor<4>,
    ours: impl Fn(Tensor<4>) -> Tensor<4>,
    reference: impl Fn(Tensor<4>) -> Tensor<4>,
) -> (Gradients, Gradients) {
    assert_close(&format!("{what}: forward"), ours(x.clone()), reference(x.clone()), 1e-5);
    let x_ours = x.clone().require_grad();
    let x_ref = x.require_grad();
    let y = ours(x_ours.clone());
    let r = Tensor::random(y.dims(), Distribution::Uniform(-1.0, 1.0), &y.device());
    let grads = weighted_sum(y, &r).backward();
    let grads_ref = weighted_sum(reference(x_ref.clone()), &r).backward();
    assert_close(&format!("{what}: ∂x"), x_ours.grad(&grads).unwrap(), x_ref.grad(&grads_ref).unwrap(), 1e-5);
    (grads, grads_ref)
}

/// The same parameter's gradient in both backward passes, to a relative 1e-5.
fn assert_same_gradient<const D: usize>(what: &str, param: Tensor<D>, grads: &(Gradients, Gradients)) {
    assert_close(what, param.grad(&grads.0).unwrap(), param.grad(&grads.1).unwrap(), 1e-5);
}

#[test]
fn conv_equals_burn_conv2d_forward_and_gradients() {
    for device in devices() {
        conv_against_conv2d(device);
    }
}

fn conv_against_conv2d(device: Device) {
    // (C_in, C_out, k, stride, padding, H, W) at batch 2: the 1×1 matmul path and the project's
    // kernel (`occ_vqvae::cpu_kernels`) with and without padding, strided, a 5×5 kernel, and
    // more output rows than one of its tiles holds.
    let cases = [
        (5, 3, 1, 1, 0, 7, 5),
        (6, 4, 1, 1, 0, 1, 9),
        (3, 5, 3, 1, 1, 7, 5),
        (4, 6, 3, 2, 1, 7, 5),
        (3, 17, 3, 1, 1, 6, 4),
        (2, 3, 3, 1, 0, 6, 5),
        (3, 4, 5, 2, 2, 9, 8),
        (16, 8, 3, 1, 1, 40, 30),
    ];
    for (i, (c_in, c_out, k, s, p, h, w)) in cases.into_iter().enumerate() {
        let what = format!("case {i} ({c_in}→{c_out}, {k}×{k}, stride {s}, pad {p}, {h}×{w})");
        let ours = ConvConfig::new([c_in, c_out], k).with_stride(s).with_padding(p).init(&device);
        assert_eq!(ours.weight.dims(), [c_out, c_in, k, k]);
        assert_eq!(ours.bias.as_ref().map(|b| b.dims()), Some([c_out]));
        let reference = Conv2d {
            weight: ours.weight.clone(),
            bias: ours.bias.clone(),
            stride: [s, s],
            kernel_size: [k, k],
            dilation: [1, 1],
            groups: 1,
            padding: PaddingConfig2d::Explicit(p, p, p, p),
        };
        let x = Tensor::<4>::random([2, c_in, h, w], Distribution::Uniform(-1.0, 1.0), &device);
        let grads =
            compare_forward_and_input_gradient(&what, x, |x| ours.forward(x), |x| reference.forward(x));
        assert_same_gradient(&format!("{what}: ∂weight"), ours.weight.val(), &grads);
        assert_same_gradient(&format!("{what}: ∂bias"), ours.bias.as_ref().unwrap().val(), &grads);

        // An input that is data (no gradient of its own), and the inference device.
        let x = Tensor::<4>::random([2, c_in, h, w], Distribution::Uniform(-1.0, 1.0), &device);
        let r = Tensor::random(ours.forward(x.clone()).dims(), Distribution::Uniform(-1.0, 1.0), &device);
        let grads = (
            weighted_sum(ours.forward(x.clone()), &r).backward(),
            weighted_sum(reference.forward(x.clone()), &r).backward(),
        );
        assert_same_gradient(&format!("{what}, data input: ∂weight"), ours.weight.val(), &grads);
        let x = x.inner();
        let (ours, reference) = (ours.valid(), reference.valid());
        assert_close(&format!("{what}: inference"), ours.forward(x.clone()), reference.forward(x), 1e-5);
    }
}

#[test]
fn norm_equals_burn_group_norm_forward_and_gradients() {
    for device in devices() {
        norm_against_group_norm(device);
    }
}

fn norm_against_group_norm(device: Device) {
    // (groups, channels, H, W, input offset): the offset checks E[x²] − E[x]² away from zero mean.
    let cases = [(2, 8, 7, 5, 0.0), (4, 4, 3, 9, 0.0), (3, 6, 5, 5, 4.0)];
    for (i, (groups, c, h, w, offset)) in cases.into_iter().enumerate() {
        let what = format!("case {i} ({groups} groups of {c} channels, {h}×{w}, offset {offset})");
        let mut ours = NormConfig::new(groups, c).with_epsilon(1e-6).init(&device);
        assert_eq!(values(ours.gamma.val()), vec![1.0; c], "{what}: γ starts at 1");
        assert_eq!(values(ours.beta.val()), vec![0.0; c], "{what}: β starts at 0");
        // Non-trivial γ and β, so the affine part is checked too.
        ours.gamma = Param::from_tensor(Tensor::random([c], Distribution::Uniform(0.5, 1.5), &device));
        ours.beta = Param::from_tensor(Tensor::random([c], Distribution::Uniform(-1.0, 1.0), &device));
        let reference = GroupNorm {
            gamma: Some(ours.gamma.clone()),
            beta: Some(ours.beta.clone()),
            num_groups: groups,
            num_channels: c,
            epsilon: 1e-6,
            affine: true,
        };
        let x = Tensor::<4>::random([2, c, h, w], Distribution::Normal(offset, 1.5), &device);
        let grads =
            compare_forward_and_input_gradient(&what, x, |x| ours.forward(x), |x| reference.forward(x));
        for (name, param) in [("γ", ours.gamma.val()), ("β", ours.beta.val())] {
            assert_same_gradient(&format!("{what}: ∂{name}"), param, &grads);
        }

        // The fused `silu(norm(x))` (the project's kernel on flex) against burn's two operations.
        let what = format!("{what}, then SiLU");
        let x = Tensor::<4>::random([2, c, h, w], Distribution::Normal(offset, 1.5), &device);
        let grads = compare_forward_and_input_gradient(
            &what,
            x.clone(),
            |x| ours.forward_silu(x),
            |x| activation::silu(reference.forward(x)),
        );
        for (name, param) in [("γ", ours.gamma.val()), ("β", ours.beta.val())] {
            assert_same_gradient(&format!("{what}: ∂{name}"), param, &grads);
        }
        let (x, ours, reference) = (x.inner(), ours.valid(), reference.valid());
        let expected = activation::silu(reference.forward(x.clone()));
        assert_close(&format!("{what}: inference"), ours.forward_silu(x), expected, 1e-5);
    }
}
