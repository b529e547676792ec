//! The occupancy VQ-VAE (OccWorld's 2D ResNet design, binary): occupancy `[B, Z, X, Y]` with the
//! height slices as channels → encoder (stem conv, ResNet blocks with GroupNorm and SiLU,
//! stride-2 downsampling) → continuous latent `z [B, C_z, X/f, Y/f]` → vector quantizer →
//! decoder mirroring the encoder → occupancy logits `[B, Z, X, Y]`. `f = 2^(levels − 1)`.

use burn::prelude::*;
use burn::tensor::module::interpolate;
use burn::tensor::ops::{InterpolateMode, InterpolateOptions};

use serde::{Deserialize, Serialize};
use span_config::{Invalid, Validate, require_finite};

use crate::conv::{Conv, ConvConfig};
use crate::norm::{Norm, NormConfig};
use crate::quantizer::{Quantized, QuantizerConfig, VectorQuantizer};

/// The architecture; a `[vqvae.model]` table in a training config.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct VqVaeConfig {
    /// `Z`: height slices, the input and output channels.
    pub height_slices: usize,
    /// `[X, Y]`: the grid's horizontal size in cells (the decoder restores it exactly).
    pub grid: [usize; 2],
    /// Base channel count.
    pub channels: usize,
    /// Channel multiplier per level; each level after the first halves the resolution.
    pub channel_mult: Vec<usize>,
    /// ResNet blocks per level.
    pub res_blocks: usize,
    /// `C_z`: latent channels.
    pub latent_dim: usize,
    /// Codebook size `K`.
    pub codes: usize,
    /// `β` of the commitment loss.
    pub beta: f64,
}

impl Default for VqVaeConfig {
    fn default() -> Self {
        Self {
            height_slices: 16,
            grid: [120, 80],
            channels: 32,
            channel_mult: vec![1, 2, 4],
            res_blocks: 1,
            latent_dim: 64,
            codes: 512,
            beta: 1.0,
        }
    }
}

impl Validate for VqVaeConfig {
    fn validate(&self) -> Result<(), Invalid> {
        let counts = [
            ("height_slices", self.height_slices),
            ("grid", self.grid[0].min(self.grid[1])),
            ("channels", self.channels),
            ("res_blocks", self.res_blocks),
            ("latent_dim", self.latent_dim),
            ("codes", self.codes),
        ];
        for (key, n) in counts {
            if n == 0 {
                return Err(Invalid::new(key, "expected at least 1"));
            }
        }
        if self.channel_mult.is_empty() || self.channel_mult.contains(&0) {
            return Err(Invalid::new("channel_mult", "expected a non-empty list of multipliers >= 1"));
        }
        for &m in &self.channel_mult {
            let c = self.channels * m;
            if !c.is_multiple_of(norm_groups(c)) {
                return Err(Invalid::new(
                    "channels",
                    format!(
                        "a level has {c} channels, which GroupNorm cannot split into {} groups \
                         (C / 4 groups up to 32 channels, then 32)",
                        norm_groups(c)
                    ),
                ));
            }
        }
        require_finite("beta", self.beta)?;
        if self.beta < 0.0 {
            return Err(Invalid::new("beta", format!("expected a number >= 0, got {}", self.beta)));
        }
        Ok(())
    }
}

fn conv3(c_in: usize, c_out: usize, stride: usize, device: &Device) -> Conv {
    ConvConfig::new([c_in, c_out], 3).with_stride(stride).with_padding(1).init(device)
}

fn norm_groups(channels: usize) -> usize {
    if channels <= 32 { (channels / 4).max(1) } else { 32 }
}

/// OccWorld's `Normalize`: `C / 4` groups up to 32 channels, then 32 groups; eps 1e-6.
fn norm(channels: usize, device: &Device) -> Norm {
    NormConfig::new(norm_groups(channels), channels).with_epsilon(1e-6).init(device)
}

/// `x' + conv2(silu(norm2(conv1(silu(norm1(x))))))`, `x'` a 1×1 projection when channels change.
#[derive(Module, Debug)]
pub struct ResBlock {
    norm1: Norm,
    conv1: Conv,
    norm2: Norm,
    conv2: Conv,
    shortcut: Option<Conv>,
}

impl ResBlock {
    fn new(c_in: usize, c_out: usize, device: &Device) -> Self {
        Self {
            norm1: norm(c_in, device),
            conv1: conv3(c_in, c_out, 1, device),
            norm2: norm(c_out, device),
            conv2: conv3(c_out, c_out, 1, device),
            shortcut: (c_in != c_out).then(|| ConvConfig::new([c_in, c_out], 1).init(device)),
        }
    }

    fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let h = self.conv1.forward(self.norm1.forward_silu(x.clone()));
        let h = self.conv2.forward(self.norm2.forward_silu(h));
        match &self.shortcut {
            Some(projection) => projection.forward(x) + h,
            None => x + h,
        }
    }
}

#[derive(Module, Debug)]
pub struct Encoder {
    stem: Conv,
    /// Per level: its ResNet blocks and, except at the last level, a stride-2 conv.
    levels: Vec<(Vec<ResBlock>, Option<Conv>)>,
    mid: ResBlock,
    norm_out: Norm,
    conv_out: Conv,
}

#[derive(Module, Debug)]
pub struct Decoder {
    conv_in: Conv,
    mid: ResBlock,
    /// Per level, coarsest first: its ResNet blocks and, except at the finest level, a 3×3
    /// conv after ×2 nearest upsampling.
    levels: Vec<(Vec<ResBlock>, Option<Conv>)>,
    norm_out: Norm,
    conv_out: Conv,
    /// `[X, Y]` at each level, finest first.
    #[module(skip)]
    sizes: Vec<[usize; 2]>,
}

/// The whole model.
#[derive(Module, Debug)]
pub struct OccVqVae {
    pub encoder: Encoder,
    pub quantizer: VectorQuantizer,
    pub decoder: Decoder,
}

impl VqVaeConfig {
    /// `[X, Y]` at each level, finest first (a stride-2, pad-1, 3×3 conv gives `ceil(n / 2)`).
    pub fn sizes(&self) -> Vec<[usize; 2]> {
        let mut sizes = vec![self.grid];
        for _ in 1..self.channel_mult.len() {
            let [x, y] = *sizes.last().expect("non-empty");
            sizes.push([x.div_ceil(2), y.div_ceil(2)]);
        }
        sizes
    }

    pub fn init(&self, device: &Device) -> OccVqVae {
        let ch: Vec<usize> = self.channel_mult.iter().map(|m| m * self.channels).collect();
        let last = *ch.last().expect("at least one level");
        let mut c_prev = self.channels;
        let mut levels = Vec::new();
        for (i, &c) in ch.iter().enumerate() {
            let blocks = (0..self.res_blocks)
                .map(|b| ResBlock::new(if b == 0 { c_prev } else { c }, c, device))
                .collect();
            let down = (i + 1 < ch.len()).then(|| conv3(c, c, 2, device));
            levels.push((blocks, down));
            c_prev = c;
        }
        let encoder = Encoder {
            stem: conv3(self.height_slices, self.channels, 1, device),
            levels,
            mid: ResBlock::new(last, last, device),
            norm_out: norm(last, device),
            conv_out: conv3(last, self.latent_dim, 1, device),
        };
        let mut levels = Vec::new();
        let mut c_prev = last;
        for (i, &c) in ch.iter().enumerate().rev() {
            let blocks = (0..self.res_blocks)
                .map(|b| ResBlock::new(if b == 0 { c_prev } else { c }, c, device))
                .collect();
            let up = (i > 0).then(|| conv3(c, c, 1, device));
            levels.push((blocks, up));
            c_prev = c;
        }
        let decoder = Decoder {
            conv_in: conv3(self.latent_dim, last, 1, device),
            mid: ResBlock::new(last, last, device),
            levels,
            norm_out: norm(self.channels * self.channel_mult[0], device),
            conv_out: conv3(self.channels * self.channel_mult[0], self.height_slices, 1, device),
            sizes: self.sizes(),
        };
        let quantizer = QuantizerConfig::new()
            .with_codes(self.codes)
            .with_dim(self.latent_dim)
            .with_beta(self.beta)
            .init(device);
        OccVqVae { encoder, quantizer, decoder }
    }
}

impl Encoder {
    /// The stem convolution's weight `[channels, Z, 3, 3]`.
    pub fn stem_weight(&self) -> Tensor<4> {
        self.stem.weight.val()
    }

    /// `[B, Z, X, Y]` occupancy (0/1) → continuous latent `[B, C_z, X/f, Y/f]`.
    pub fn forward(&self, occupancy: Tensor<4>) -> Tensor<4> {
        let mut h = self.stem.forward(occupancy);
        for (blocks, down) in &self.levels {
            for block in blocks {
                h = block.forward(h);
            }
            if let Some(down) = down {
                h = down.forward(h);
            }
        }
        let h = self.mid.forward(h);
        self.conv_out.forward(self.norm_out.forward_silu(h))
    }
}

impl Decoder {
    /// The output convolution's weight `[Z, channels, 3, 3]`.
    pub fn out_weight(&self) -> Tensor<4> {
        self.conv_out.weight.val()
    }

    /// Latent `[B, C_z, X/f, Y/f]` → occupancy logits `[B, Z, X, Y]`.
    pub fn forward(&self, z: Tensor<4>) -> Tensor<4> {
        let mut h = self.mid.forward(self.conv_in.forward(z));
        let depth = self.levels.len();
        for (k, (blocks, up)) in self.levels.iter().enumerate() {
            for block in blocks {
                h = block.forward(h);
            }
            if let Some(up) = up {
                // Level `depth - 1 - k` goes up to the size of the level above it.
                let size = self.sizes[depth - 2 - k];
                let options = InterpolateOptions::new(InterpolateMode::Nearest).with_output_size(size);
                h = up.forward(interpolate(h, options));
            }
        }
        self.conv_out.forward(self.norm_out.forward_silu(h))
    }
}

impl OccVqVae {
    /// The continuous latent SPAN-Nav's spatial token carries: `[B, C_z, X/f, Y/f]`.
    pub fn encode(&self, occupancy: Tensor<4>) -> Tensor<4> {
        self.encoder.forward(occupancy)
    }

    /// Quantizes a latent through the codebook (the discrete-token ablation).
    pub fn quantize(&self, z: Tensor<4>) -> Quantized {
        self.quantizer.quantize(z)
    }

    /// Occupancy logits `[B, Z, X, Y]` from a latent (continuous or quantized).
    pub fn decode(&self, z: Tensor<4>) -> Tensor<4> {
        self.decoder.forward(z)
    }
}
