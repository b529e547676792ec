//! The fused operations on flex, with autodiff, against the same functions composed of burn's
//! operations: attention (`model::attention`; outputs and the gradients of `q`, `k` and `v`,
//! with and without a mask broadcast over batch and heads), the tanh and exact GELU (`model::gelu`),
//! LayerNorm and RMSNorm (`model::norm`), the rotary embedding (`model::rotary`) and the gated
//! activation (`model::swiglu`).

use burn::prelude::*;
use burn::tensor::Distribution;
use model::attention::attention;
use model::gelu::{gelu, gelu_tanh};
use model::rotary::{apply_rotary, rotate_half};
use model::swiglu::swiglu;

fn composed(q: Tensor<4>, k: Tensor<4>, v: Tensor<4>, bias: Option<Tensor<4>>, scale: f64) -> Tensor<4> {
    let scores = q.matmul(k.swap_dims(2, 3)).mul_scalar(scale);
    let scores = match bias {
        Some(b) => scores + b,
        None => scores,
    };
    burn::tensor::activation::softmax(scores, 3).matmul(v)
}

fn host<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().try_to_vec::<f32>().unwrap()
}

fn assert_close(name: &str, got: Vec<f32>, want: Vec<f32>) {
    assert_eq!(got.len(), want.len(), "{name}");
    for (i, (g, w)) in got.iter().zip(&want).enumerate() {
        assert!((g - w).abs() <= 1e-5 + 1e-4 * w.abs(), "{name}[{i}]: {g} vs {w}");
    }
}

#[test]
fn the_fused_attention_and_its_gradients_equal_the_composed_ones() {
    let device = Device::flex().autodiff();
    let (b, h, sq, sk, d, e) = (2, 3, 5, 7, 4, 6);
    let causal: Vec<f32> =
        (0..sq * sk).map(|x| if x % sk > x / sk + 2 { f32::NEG_INFINITY } else { 0.0 }).collect();
    let mask = Tensor::<4>::from_data(TensorData::new(causal, [1, 1, sq, sk]), &device);
    for bias in [None, Some(mask)] {
        let leaf = |shape: [usize; 4]| {
            Tensor::<4>::random(shape, Distribution::Normal(0.0, 1.0), &device).require_grad()
        };
        let (q, k, v) = (leaf([b, h, sq, d]), leaf([b, h, sk, d]), leaf([b, h, sk, e]));
        let weights = Tensor::<4>::random([b, h, sq, e], Distribution::Normal(0.0, 1.0), &device);
        let run = |f: fn(Tensor<4>, Tensor<4>, Tensor<4>, Option<Tensor<4>>, f64) -> Tensor<4>| {
            let out = f(q.clone(), k.clone(), v.clone(), bias.clone(), 0.5);
            let grads = (out.clone() * weights.clone()).sum().backward();
            let grad = |t: &Tensor<4>| host(t.grad(&grads).unwrap());
            (host(out), grad(&q), grad(&k), grad(&v))
        };
        let (fused, reference) = (run(attention), run(composed));
        assert_close("out", fused.0, reference.0);
        assert_close("dq", fused.1, reference.1);
        assert_close("dk", fused.2, reference.2);
        assert_close("dv", fused.3, reference.3);
    }
}

#[test]
fn a_query_that_may_see_nothing_gets_zero_from_the_kernel() {
    // The composed softmax gives NaN here: zero shows the kernel ran.
    let device = Device::flex().autodiff();
    let q = Tensor::<4>::ones([1, 1, 2, 2], &device);
    let v = Tensor::<4>::ones([1, 1, 3, 2], &device);
    let bias = Tensor::<4>::from_data(
        TensorData::new(
            vec![f32::NEG_INFINITY, f32::NEG_INFINITY, f32::NEG_INFINITY, 0.0, 0.0, 0.0],
            [1, 1, 2, 3],
        ),
        &device,
    );
    let out = host(attention(q, Tensor::ones([1, 1, 3, 2], &device), v, Some(bias), 1.0));
    assert_eq!(out, [0.0, 0.0, 1.0, 1.0]);
}

#[test]
fn the_fused_rotary_embedding_and_its_gradient_equal_the_composed_ones() {
    let device = Device::flex().autodiff();
    let normal = |shape: [usize; 4]| Tensor::<4>::random(shape, Distribution::Normal(0.0, 1.0), &device);
    // The text model's layout: `x [B, H, S, d]` made by swapping dimensions (not contiguous),
    // `cos` and `sin` `[B, 1, S, d]`; and the vision tower's, `[N, H, d]` against `[N, 1, d]`
    // (as `[1, N, H, d]` here).
    for (x_shape, c_shape, swapped) in
        [([2, 5, 3, 8], [2, 1, 3, 8], true), ([1, 9, 2, 4], [1, 9, 1, 4], false)]
    {
        let [b, h, s, d] = x_shape;
        let leaf = normal(if swapped { [b, s, h, d] } else { x_shape }).require_grad();
        // Made again for each run: a backward pass consumes the graph of the swap.
        let x = || if swapped { leaf.clone().swap_dims(1, 2) } else { leaf.clone() };
        let (cos, sin) = (normal(c_shape), normal(c_shape));
        let weights = normal(x_shape);
        let composed = |x: Tensor<4>, cos: Tensor<4>, sin: Tensor<4>| x.clone() * cos + rotate_half(x) * sin;
        let run = |f: &dyn Fn(Tensor<4>, Tensor<4>, Tensor<4>) -> Tensor<4>| {
            let y = f(x(), cos.clone(), sin.clone());
            let grads = (y.clone() * weights.clone()).sum().backward();
            (host(y), host(leaf.grad(&grads).unwrap()))
        };
        let (fused, reference) = (run(&apply_rotary), run(&composed));
        assert_close("rotary", fused.0, reference.0);
        assert_close("rotary'", fused.1, reference.1);
    }
}

#[test]
fn the_fused_swiglu_and_its_gradients_equal_the_composed_ones() {
    let device = Device::flex().autodiff();
    let leaf = || Tensor::<3>::random([2, 5, 24], Distribution::Normal(0.0, 3.0), &device).require_grad();
    let (gate, up) = (leaf(), leaf());
    let weights = Tensor::<3>::random([2, 5, 24], Distribution::Normal(0.0, 1.0), &device);
    let composed = |g: Tensor<3>, u: Tensor<3>| burn::tensor::activation::silu(g) * u;
    let run = |f: &dyn Fn(Tensor<3>, Tensor<3>) -> Tensor<3>| {
        let y = f(gate.clone(), up.clone());
        let grads = (y.clone() * weights.clone()).sum().backward();
        (host(y), host(gate.grad(&grads).unwrap()), host(up.grad(&grads).unwrap()))
    };
    let (fused, reference) = (run(&swiglu), run(&composed));
    assert_close("swiglu", fused.0, reference.0);
    assert_close("d gate", fused.1, reference.1);
    assert_close("d up", fused.2, reference.2);
}

#[test]
fn the_fused_gelus_and_their_gradients_equal_burns() {
    let device = Device::flex().autodiff();
    let x = Tensor::<2>::random([7, 33], Distribution::Normal(0.0, 3.0), &device).require_grad();
    let weights = Tensor::<2>::random([7, 33], Distribution::Normal(0.0, 1.0), &device);
    let run = |f: fn(Tensor<2>) -> Tensor<2>| {
        let y = f(x.clone());
        let grads = (y.clone() * weights.clone()).sum().backward();
        (host(y), host(x.grad(&grads).unwrap()))
    };
    let (fused, reference) = (run(gelu_tanh), run(burn::tensor::activation::gelu_approximate));
    assert_close("gelu", fused.0, reference.0);
    assert_close("gelu'", fused.1, reference.1);
    let (fused, reference) = (run(gelu), run(burn::tensor::activation::gelu));
    assert_close("exact gelu", fused.0, reference.0);
    assert_close("exact gelu'", fused.1, reference.1);
}

#[test]
fn the_fused_norms_and_their_gradients_equal_the_composed_ones() {
    use model::qwen3vl::layers::{LayerNorm, RmsNorm};
    let device = Device::flex().autodiff();
    let x = Tensor::<3>::random([3, 5, 16], Distribution::Normal(0.5, 2.0), &device).require_grad();
    let weights = Tensor::<3>::random([3, 5, 16], Distribution::Normal(0.0, 1.0), &device);
    let mut layer = LayerNorm::new(16, 1e-6, &device);
    layer.weight =
        burn::module::Param::from_tensor(Tensor::random([16], Distribution::Normal(1.0, 0.3), &device));
    layer.bias =
        burn::module::Param::from_tensor(Tensor::random([16], Distribution::Normal(0.0, 0.3), &device));
    let mut rms = RmsNorm::new(16, 1e-6, &device);
    rms.weight = layer.weight.clone();
    let grads_of = |y: Tensor<3>, params: &[&Tensor<1>]| {
        let grads = (y.clone() * weights.clone()).sum().backward();
        let mut out = vec![host(y), host(x.grad(&grads).unwrap())];
        out.extend(params.iter().map(|p| host(p.grad(&grads).unwrap())));
        out
    };
    let (w, b) = (layer.weight.val(), layer.bias.val());
    let fused = grads_of(layer.forward(x.clone()), &[&w, &b]);
    let mean = x.clone().mean_dim(2);
    let centred = x.clone() - mean;
    let variance = centred.clone().square().mean_dim(2);
    let composed = centred * variance.add_scalar(1e-6).sqrt().recip() * w.clone().unsqueeze::<3>()
        + b.clone().unsqueeze::<3>();
    for (name, (f, c)) in
        ["y", "dx", "dγ", "dβ"].iter().zip(fused.into_iter().zip(grads_of(composed, &[&w, &b])))
    {
        assert_close(&format!("layer norm {name}"), f, c);
    }
    let w = rms.weight.val();
    let fused = grads_of(rms.forward(x.clone()), &[&w]);
    let variance = x.clone().square().mean_dim(2);
    let composed = x.clone() * variance.add_scalar(1e-6).sqrt().recip() * w.clone().unsqueeze::<3>();
    for (name, (f, c)) in ["y", "dx", "dγ"].iter().zip(fused.into_iter().zip(grads_of(composed, &[&w]))) {
        assert_close(&format!("rms norm {name}"), f, c);
    }
}
