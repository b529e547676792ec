//! Square-kernel 2-D convolution whose 1×1 case is a matmul.
//!
//! burn derives a convolution's weight gradient as a second convolution whose kernel is the
//! whole output gradient (`[C_out, B, H, W]`); on the `flex` CPU backend that costs several
//! forward passes, and for a 1×1 kernel, where the forward pass is a plain matmul, about ten (the
//! decoder's 64→32 shortcut at 120×80, batch 8: ~115 ms forward and backward with `Conv2d`,
//! ~45 ms as a matmul). A 1×1 convolution is written here as `weight [1, C_out, C_in] @ x [B, C_in,
//! H·W]`, so its forward pass and both gradients are matmuls; larger kernels go to burn's `conv2d`
//! (an im2col + matmul of them was measured slower on `flex`: the `[B, C·k², H·W]` patch matrix
//! and its gradient cost more memory traffic than `conv2d`'s slow weight gradient). Parameters
//! are those of `Conv2d` (`weight [C_out, C_in, k, k]`, `bias [C_out]`), drawn the same way and
//! under the same names, so saved weights keep their paths.
//!
//! **Small batches.** In that weight-gradient convolution the batch plays the input channels;
//! `flex` sends a convolution with at most 4 input and 16 output channels to a scalar
//! small-channel kernel (`SMALL_CHANNEL_{IN,OUT}_THRESHOLD` in burn-flex's `ops/conv.rs`), so a
//! trained `k > 1` convolution of 2–4 rows with at most 16 output channels (the VQ-VAE's
//! full-resolution convolutions in a SPAN-Nav batch) ran 3–4× slower forward and backward than
//! the same convolution on 5 rows (b4 16→16 3×3 at 60×40: 86 ms against 28 ms; `cargo bench -p
//! occ-vqvae --bench conv` compares the two). Such a convolution runs on its input padded with
//! zero rows to 5: zero rows add nothing to the weight gradient, and their outputs are dropped.

use burn::module::Param;
use burn::nn::PaddingConfig2d;
use burn::nn::conv::Conv2dConfig;
use burn::prelude::*;
use burn::tensor::module::conv2d;
use burn::tensor::ops::ConvOptions;

/// burn-flex's small-channel convolution thresholds (input, output channels); see the module docs.
const SMALL_CHANNELS_IN: usize = 4;
const SMALL_CHANNELS_OUT: usize = 16;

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
            let options = ConvOptions::new([s, s], [p, p], [1, 1], 1);
            let slow_weight_gradient = (2..=SMALL_CHANNELS_IN).contains(&b)
                && c_out <= SMALL_CHANNELS_OUT
                && self.weight.val().is_require_grad();
            if !slow_weight_gradient {
                return conv2d(x, self.weight.val(), bias, options);
            }
            let zeros = Tensor::zeros([SMALL_CHANNELS_IN + 1 - b, c, h, w], &x.device());
            return conv2d(Tensor::cat(vec![x, zeros], 0), self.weight.val(), bias, options).narrow(0, 0, b);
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
