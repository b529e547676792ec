//! Small layers shared by the vision encoder and the text decoder, with HF parameter names
//! (`weight`, `bias`) so checkpoints map by path.

use burn::module::Param;
use burn::nn::{Linear, LinearConfig};
use burn::prelude::*;

/// `weight · x / sqrt(mean(x²) + eps)` over the last dimension (transformers' `Qwen3VLTextRMSNorm`);
/// one kernel on the CPU backends (`crate::norm`).
#[derive(Module, Debug)]
pub struct RmsNorm {
    pub weight: Param<Tensor<1>>,
    #[module(skip)]
    pub eps: f64,
}

impl RmsNorm {
    pub fn new(size: usize, eps: f64, device: &Device) -> Self {
        Self { weight: Param::from_tensor(Tensor::ones([size], device)), eps }
    }

    pub fn forward<const D: usize>(&self, x: Tensor<D>) -> Tensor<D> {
        let weight = self.weight.val();
        crate::norm::norm(x, weight.clone(), None, self.eps, |x| {
            let variance = x.clone().square().mean_dim(D - 1);
            x * variance.add_scalar(self.eps).sqrt().recip() * weight.unsqueeze::<D>()
        })
    }
}

/// `(x − mean) / sqrt(var + eps) · weight + bias` over the last dimension (`nn.LayerNorm`); one
/// kernel on the CPU backends (`crate::norm`).
#[derive(Module, Debug)]
pub struct LayerNorm {
    pub weight: Param<Tensor<1>>,
    pub bias: Param<Tensor<1>>,
    #[module(skip)]
    pub eps: f64,
}

impl LayerNorm {
    pub fn new(size: usize, eps: f64, device: &Device) -> Self {
        Self {
            weight: Param::from_tensor(Tensor::ones([size], device)),
            bias: Param::from_tensor(Tensor::zeros([size], device)),
            eps,
        }
    }

    pub fn forward<const D: usize>(&self, x: Tensor<D>) -> Tensor<D> {
        let (weight, bias) = (self.weight.val(), self.bias.val());
        crate::norm::norm(x, weight.clone(), Some(bias.clone()), self.eps, |x| {
            let mean = x.clone().mean_dim(D - 1);
            let centred = x - mean;
            let variance = centred.clone().square().mean_dim(D - 1);
            centred * variance.add_scalar(self.eps).sqrt().recip() * weight.unsqueeze::<D>()
                + bias.unsqueeze::<D>()
        })
    }
}

/// A burn `Linear` (weight `[in, out]`; HF stores `[out, in]`, the loader transposes).
pub fn linear(d_in: usize, d_out: usize, bias: bool, device: &Device) -> Linear {
    LinearConfig::new(d_in, d_out).with_bias(bias).init(device)
}

/// Rotary position embedding (`crate::rotary`: one fused kernel on the CPU backends).
pub use crate::rotary::{apply_rotary, rotate_half};

/// Softmax attention (`crate::attention`: one fused kernel on the CPU backends).
pub use crate::attention::attention;

/// `[B, H_kv, S, d]` → `[B, H_kv · n, S, d]`, each kv head repeated for its `n` query heads.
pub fn repeat_kv(x: Tensor<4>, n: usize) -> Tensor<4> {
    if n == 1 {
        return x;
    }
    let [b, h, s, d] = x.dims();
    x.unsqueeze_dim::<5>(2).expand([b, h, n, s, d]).reshape([b, h * n, s, d])
}

/// Host `f32` values of a tensor (tests, inspection).
pub fn to_host<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().convert::<f32>().try_to_vec::<f32>().expect("converted to f32")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn norms_match_hand_computed_values() {
        let device = Device::flex();
        let x = Tensor::<2>::from_floats([[1.0, 2.0, 3.0, 4.0]], &device);
        let rms = RmsNorm::new(4, 0.0, &device).forward(x.clone());
        let r = (30.0f32 / 4.0).sqrt();
        for (got, want) in to_host(rms).iter().zip([1.0 / r, 2.0 / r, 3.0 / r, 4.0 / r]) {
            assert!((got - want).abs() < 1e-6);
        }
        let ln = LayerNorm::new(4, 0.0, &device).forward(x);
        let s = 1.25f32.sqrt();
        for (got, want) in to_host(ln).iter().zip([-1.5 / s, -0.5 / s, 0.5 / s, 1.5 / s]) {
            assert!((got - want).abs() < 1e-6);
        }
    }

    #[test]
    fn rotate_half_and_repeat_kv() {
        let device = Device::flex();
        let x = Tensor::<1>::from_floats([1.0, 2.0, 3.0, 4.0], &device);
        assert_eq!(to_host(rotate_half(x)), vec![-3.0, -4.0, 1.0, 2.0]);
        let kv = Tensor::<4>::from_floats([[[[1.0]], [[2.0]]]], &device); // [1, 2, 1, 1]
        assert_eq!(to_host(repeat_kv(kv, 2)), vec![1.0, 1.0, 2.0, 2.0]);
    }
}
