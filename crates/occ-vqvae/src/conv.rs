//! Square-kernel 2-D convolution: a matmul for a plain 1×1 kernel (stride 1, no padding), else
//! [`conv_kernel`](crate::conv_kernel) on the CPU backends, `flex` and `ndarray` (in `f32`, with a
//! bias), and burn's `conv2d` elsewhere (wgpu).
//!
//! burn derives a convolution's weight gradient as a second convolution whose kernel is the
//! whole output gradient (`[C_out, B, H, W]`) and its input gradient as a transposed
//! convolution; on the `flex` CPU backend those cost several forward passes each. A 1×1
//! convolution is written here as `weight [1, C_out, C_in] @ x [B, C_in, H·W]`, so its forward
//! pass and both gradients are matmuls on every backend; any other convolution on `flex` or
//! `ndarray` (in `f32`, with a bias) runs the project's implicit-GEMM kernel, whose gradients are
//! matmuls too ([`cpu_kernels`](crate::cpu_kernels)); on other backends it goes to burn's `conv2d`.
//! Parameters are those of `Conv2d` (`weight [C_out, C_in, k, k]`, `bias [C_out]`), drawn the same
//! way and under the same names, so saved weights keep their paths.

use burn::module::Param;
use burn::nn::PaddingConfig2d;
use burn::nn::conv::Conv2dConfig;
use burn::prelude::*;
use burn::tensor::module::conv2d;
use burn::tensor::ops::ConvOptions;

use crate::cpu_kernels;

/// A `k × k` convolution with stride `s` and zero padding `p` on every side, with a bias.
#[derive(Config, Debug)]
pub struct ConvConfig {
    /// `[C_in, C_out]`.
    pub channels: [usize; 2],
    /// `k`.
    pub kernel: usize,
    #[config(default = 1)]
    pub stride: usize,
    #[config(default = 0)]
    pub padding: usize,
}

/// See [`ConvConfig`]; `[B, C_in, H, W]` → `[B, C_out, (H + 2p − k) / s + 1, (W + 2p − k) / s + 1]`.
#[derive(Module, Debug)]
pub struct Conv {
    /// `[C_out, C_in, k, k]`.
    pub weight: Param<Tensor<4>>,
    /// `[C_out]`.
    pub bias: Option<Param<Tensor<1>>>,
    stride: usize,
    padding: usize,
}

impl ConvConfig {
    /// Parameters drawn exactly as `Conv2d`'s (its initializer, fan-in and fan-out).
    pub fn init(&self, device: &Device) -> Conv {
        let (k, p) = (self.kernel, self.padding);
        let reference = Conv2dConfig::new(self.channels, [k, k])
            .with_stride([self.stride, self.stride])
            .with_padding(PaddingConfig2d::Explicit(p, p, p, p))
            .init(device);
        Conv { weight: reference.weight, bias: reference.bias, stride: self.stride, padding: p }
    }
}

impl Conv {
    /// `[B, C_in, H, W]` → `[B, C_out, H_out, W_out]`.
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let [c_out, c_in, k, _] = self.weight.dims();
        let (s, p) = (self.stride, self.padding);
        let bias = self.bias.as_ref().map(|bias| bias.val());
        let [b, c, h, w] = x.dims();
        if k > 1 || s > 1 || p > 0 {
            return match bias {
                Some(bias) => cpu_kernels::conv2d(x, self.weight.val(), bias, s, p),
                None => conv2d(x, self.weight.val(), None, ConvOptions::new([s, s], [p, p], [1, 1], 1)),
            };
        }
        assert_eq!(c, c_in, "the convolution expects {c_in} input channels, got {c}");
        let y = self.weight.val().reshape([1, c_out, c_in]).matmul(x.reshape([b, c, h * w]));
        let y = match bias {
            Some(bias) => y + bias.reshape([1, c_out, 1]),
            None => y,
        };
        y.reshape([b, c_out, h, w])
    }
}
