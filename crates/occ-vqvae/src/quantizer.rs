//! The vector quantizer (OccWorld's `VectorQuantizer`): nearest codebook entry per latent cell,
//! straight-through gradient, codebook and commitment losses, and re-initialisation of codes
//! that no latent uses.

use burn::module::Param;
use burn::prelude::*;
use burn::tensor::Distribution;

#[derive(Config, Debug)]
pub struct QuantizerConfig {
    /// `K`: number of codes.
    #[config(default = 512)]
    pub codes: usize,
    /// `C_z`: code (latent) dimension.
    #[config(default = 64)]
    pub dim: usize,
    /// `β`: weight of the commitment term.
    #[config(default = 1.0)]
    pub beta: f64,
}

/// A codebook `[K, C_z]`.
#[derive(Module, Debug)]
pub struct VectorQuantizer {
    pub codebook: Param<Tensor<2>>,
    pub beta: f64,
}

/// The quantization of a latent map.
#[derive(Debug, Clone)]
pub struct Quantized {
    /// Straight-through quantized latents `[B, C_z, H, W]`: the codes' values, the latents'
    /// gradient.
    pub z_q: Tensor<4>,
    /// Code index per cell `[B, H, W]`.
    pub indices: Tensor<3, Int>,
    /// `mean((z_q − sg[z])²)`: moves the codes towards the latents.
    pub codebook_loss: Tensor<1>,
    /// `mean((z − sg[z_q])²)`: keeps the encoder close to its codes.
    pub commitment_loss: Tensor<1>,
    /// `codebook_loss + β · commitment_loss`.
    pub loss: Tensor<1>,
}

impl QuantizerConfig {
    /// Codes drawn uniformly from `[-1/K, 1/K]`, as the reference.
    pub fn init(&self, device: &Device) -> VectorQuantizer {
        let bound = 1.0 / self.codes as f64;
        let codebook = Tensor::random([self.codes, self.dim], Distribution::Uniform(-bound, bound), device);
        VectorQuantizer { codebook: Param::from_tensor(codebook), beta: self.beta }
    }
}

/// `[B, C, H, W]` → `[B·H·W, C]` (cells in `b, h, w` order).
fn cells(z: Tensor<4>) -> Tensor<2> {
    let [b, c, h, w] = z.dims();
    z.permute([0, 2, 3, 1]).reshape([b * h * w, c])
}

impl VectorQuantizer {
    /// Index of the nearest code (squared Euclidean distance; ties to the lowest index) for each
    /// cell of `z` `[B, C_z, H, W]`, as `[B, H, W]`.
    pub fn nearest(&self, z: Tensor<4>) -> Tensor<3, Int> {
        let [b, _, h, w] = z.dims();
        let flat = cells(z);
        let codes = self.codebook.val();
        let distance = flat.clone().square().sum_dim(1)
            - flat.matmul(codes.clone().transpose()).mul_scalar(2.0)
            + codes.square().sum_dim(1).transpose();
        distance.argmin(1).reshape([b, h, w])
    }

    /// The codes' values for `indices` `[B, H, W]`, as `[B, C_z, H, W]`.
    pub fn lookup(&self, indices: Tensor<3, Int>) -> Tensor<4> {
        let [b, h, w] = indices.dims();
        let c = self.codebook.dims()[1];
        self.codebook
            .val()
            .select(0, indices.reshape([b * h * w]))
            .reshape([b, h, w, c])
            .permute([0, 3, 1, 2])
    }

    /// Quantizes `z` `[B, C_z, H, W]`.
    pub fn quantize(&self, z: Tensor<4>) -> Quantized {
        let indices = self.nearest(z.clone().detach());
        let q = self.lookup(indices.clone());
        let codebook_loss = (q.clone() - z.clone().detach()).square().mean();
        let commitment_loss = (z.clone() - q.clone().detach()).square().mean();
        let loss = codebook_loss.clone() + commitment_loss.clone().mul_scalar(self.beta);
        let z_q = z.clone() + (q - z).detach();
        Quantized { z_q, indices, codebook_loss, commitment_loss, loss }
    }

    /// How many cells use each code.
    pub fn usage(&self, indices: Tensor<3, Int>) -> Vec<u64> {
        let mut counts = vec![0u64; self.codebook.dims()[0]];
        for i in indices.into_data().convert::<i64>().iter::<i64>() {
            counts[i as usize] += 1;
        }
        counts
    }

    /// Replaces every code with a zero in `counts` by a latent cell of `z` `[B, C_z, H, W]`
    /// (cells taken in a fixed pseudo-random order from `seed`). Used codes are untouched.
    pub fn reinit_dead(self, counts: &[u64], z: Tensor<4>, seed: u64) -> Self {
        let flat = cells(z.detach());
        let [n, c] = flat.dims();
        let dead: Vec<usize> = counts.iter().enumerate().filter(|&(_, &k)| k == 0).map(|(i, _)| i).collect();
        if dead.is_empty() || n == 0 {
            return self;
        }
        let latents: Vec<f32> =
            flat.into_data().convert::<f32>().try_to_vec::<f32>().expect("converted to f32");
        let mut state = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
        let beta = self.beta;
        let codes_trainable = self.codebook.val().is_require_grad();
        let codebook = self.codebook.map(|codes| {
            let device = codes.device();
            let k = codes.dims()[0];
            let mut values: Vec<f32> =
                codes.into_data().convert::<f32>().try_to_vec::<f32>().expect("converted to f32");
            for &code in &dead {
                state ^= state << 13;
                state ^= state >> 7;
                state ^= state << 17;
                let cell = (state % n as u64) as usize;
                values[code * c..(code + 1) * c].copy_from_slice(&latents[cell * c..(cell + 1) * c]);
            }
            let replaced = Tensor::from_data(TensorData::new(values, [k, c]), &device);
            // A fresh tensor does not track gradients: keep the codebook trainable.
            if codes_trainable { replaced.require_grad() } else { replaced }
        });
        Self { codebook, beta }
    }
}
