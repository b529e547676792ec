//! The vision encoder (transformers' `Qwen3VLVisionModel`): patch embedding, learned position
//! embeddings resampled bilinearly to each image's grid, axial 2D RoPE, pre-LN blocks with full
//! attention inside each frame, the 2×2 patch merger and the DeepStack mergers.
//!
//! Patches arrive in merge-window order (the processor's): for each image, each temporal patch,
//! each `m × m` window row-major, the window's `m²` patches row-major.

use burn::nn::{Embedding, EmbeddingConfig, Linear};
use burn::prelude::*;

use crate::gelu::{gelu, gelu_tanh};

use super::config::{Qwen3VlConfig, VisionConfig};
use super::error::InputError;
use super::layers::{LayerNorm, apply_rotary, attention, linear};
use super::rope::vision_cos_sin;

/// `Conv3d(C, hidden, kernel = stride = (T, P, P))` on each patch, held as the equivalent
/// `Linear(C·T·P·P → hidden)` (the loader flattens the conv kernel).
#[derive(Module, Debug)]
pub struct PatchEmbed {
    pub proj: Linear,
}

#[derive(Module, Debug)]
pub struct VisionAttention {
    pub qkv: Linear,
    pub proj: Linear,
}

#[derive(Module, Debug)]
pub struct VisionMlp {
    pub linear_fc1: Linear,
    pub linear_fc2: Linear,
}

#[derive(Module, Debug)]
pub struct VisionBlock {
    pub norm1: LayerNorm,
    pub norm2: LayerNorm,
    pub attn: VisionAttention,
    pub mlp: VisionMlp,
}

/// `m²` neighbouring patches → one LLM token: LayerNorm (per patch, or after the shuffle for the
/// DeepStack mergers), `fc1`, exact GELU, `fc2`.
#[derive(Module, Debug)]
pub struct PatchMerger {
    pub norm: LayerNorm,
    pub linear_fc1: Linear,
    pub linear_fc2: Linear,
    #[module(skip)]
    pub postshuffle_norm: bool,
}

#[derive(Module, Debug)]
pub struct VisionModel {
    pub patch_embed: PatchEmbed,
    pub pos_embed: Embedding,
    pub blocks: Vec<VisionBlock>,
    pub merger: PatchMerger,
    pub deepstack_merger_list: Vec<PatchMerger>,
    #[module(skip)]
    pub config: VisionConfig,
}

/// The encoder's outputs for a batch of images.
#[derive(Debug, Clone)]
pub struct VisionOutput {
    /// `[N / m², out_hidden]`: one embedding per image token, images in order.
    pub embeds: Tensor<2>,
    /// One `[N / m², out_hidden]` per DeepStack level.
    pub deepstack: Vec<Tensor<2>>,
}

impl PatchMerger {
    fn new(v: &VisionConfig, postshuffle_norm: bool, device: &Device) -> Self {
        let merged = v.hidden_size * v.spatial_merge_size * v.spatial_merge_size;
        Self {
            norm: LayerNorm::new(if postshuffle_norm { merged } else { v.hidden_size }, 1e-6, device),
            linear_fc1: linear(merged, merged, true, device),
            linear_fc2: linear(merged, v.out_hidden_size, true, device),
            postshuffle_norm,
        }
    }

    /// `[N, hidden]` → `[N / m², out_hidden]`.
    pub fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        let [n, hidden] = x.dims();
        let merged = self.linear_fc1.weight.dims()[0];
        let x = if self.postshuffle_norm {
            self.norm.forward(x.reshape([n * hidden / merged, merged]))
        } else {
            self.norm.forward(x).reshape([n * hidden / merged, merged])
        };
        self.linear_fc2.forward(gelu(self.linear_fc1.forward(x)))
    }
}

impl VisionModel {
    pub fn new(config: &Qwen3VlConfig, device: &Device) -> Self {
        let v = &config.vision;
        let blocks = (0..v.depth)
            .map(|_| VisionBlock {
                norm1: LayerNorm::new(v.hidden_size, 1e-6, device),
                norm2: LayerNorm::new(v.hidden_size, 1e-6, device),
                attn: VisionAttention {
                    qkv: linear(v.hidden_size, 3 * v.hidden_size, true, device),
                    proj: linear(v.hidden_size, v.hidden_size, true, device),
                },
                mlp: VisionMlp {
                    linear_fc1: linear(v.hidden_size, v.intermediate_size, true, device),
                    linear_fc2: linear(v.intermediate_size, v.hidden_size, true, device),
                },
            })
            .collect();
        Self {
            patch_embed: PatchEmbed { proj: linear(config.patch_len(), v.hidden_size, true, device) },
            pos_embed: EmbeddingConfig::new(v.num_position_embeddings, v.hidden_size).init(device),
            blocks,
            merger: PatchMerger::new(v, false, device),
            deepstack_merger_list: v
                .deepstack_visual_indexes
                .iter()
                .map(|_| PatchMerger::new(v, true, device))
                .collect(),
            config: v.clone(),
        }
    }

    /// `(row, col)` of every patch in merge-window order, frame after frame.
    pub fn patch_positions(&self, grids: &[[usize; 3]]) -> Vec<(usize, usize)> {
        let m = self.config.spatial_merge_size;
        let mut out = Vec::new();
        for &[t, h, w] in grids {
            for _ in 0..t {
                for block_row in 0..h / m {
                    for block_col in 0..w / m {
                        for in_row in 0..m {
                            for in_col in 0..m {
                                out.push((block_row * m + in_row, block_col * m + in_col));
                            }
                        }
                    }
                }
            }
        }
        out
    }

    /// Checks `grids` against `pixel_values` `[N, C·T·P·P]`.
    pub fn check_inputs(
        &self,
        patches: usize,
        patch_len: usize,
        grids: &[[usize; 3]],
    ) -> Result<(), InputError> {
        let m = self.config.spatial_merge_size;
        let want_len = self.patch_embed.proj.weight.dims()[0];
        if patch_len != want_len {
            return Err(InputError::vision(format!(
                "pixel_values rows have {patch_len} values; expected C·T·P·P = {want_len}"
            )));
        }
        for (i, &[t, h, w]) in grids.iter().enumerate() {
            if t == 0 || h == 0 || w == 0 || h % m != 0 || w % m != 0 {
                return Err(InputError::vision(format!(
                    "image_grid_thw row {i} = [{t}, {h}, {w}]: expected positive sizes with h and w multiples of {m}"
                )));
            }
        }
        let total: usize = grids.iter().map(|g| g.iter().product::<usize>()).sum();
        if total != patches {
            return Err(InputError::vision(format!(
                "image_grid_thw covers {total} patches but pixel_values has {patches} rows"
            )));
        }
        Ok(())
    }

    /// Learned position embeddings resampled to each grid (bilinear, align_corners), `[N, hidden]`.
    fn position_embeddings(
        &self,
        positions: &[(usize, usize)],
        grids: &[[usize; 3]],
        device: &Device,
    ) -> Tensor<2> {
        let side = (self.config.num_position_embeddings as f64).sqrt().round() as usize;
        let taps = |index: usize, size: usize| -> [(usize, f32); 2] {
            let src = index as f32 * (side - 1) as f32 / (size.max(2) - 1) as f32;
            let floor = src.floor();
            let f = floor as usize;
            [
                (f.min(side - 1), (1.0 - (src - floor)).max(0.0)),
                ((f + 1).min(side - 1), (1.0 - (floor + 1.0 - src).abs()).max(0.0)),
            ]
        };
        let mut index = Vec::with_capacity(positions.len() * 4);
        let mut weight = Vec::with_capacity(positions.len() * 4);
        let sizes = grids.iter().flat_map(|&[t, h, w]| std::iter::repeat_n((h, w), t * h * w));
        for (&(row, col), (h, w)) in positions.iter().zip(sizes) {
            for (ri, rw) in taps(row, h) {
                for (ci, cw) in taps(col, w) {
                    index.push((ri * side + ci) as i64);
                    weight.push(rw * cw);
                }
            }
        }
        let n = positions.len();
        let hidden = self.config.hidden_size;
        let index = Tensor::<1, Int>::from_data(TensorData::new(index, [n * 4]), device);
        let weight = Tensor::<2>::from_data(TensorData::new(weight, [n * 4, 1]), device);
        (self.pos_embed.weight.val().select(0, index) * weight)
            .reshape([n, 4, hidden])
            .sum_dim(1)
            .reshape([n, hidden])
    }

    /// Encodes `pixel_values` `[N, C·T·P·P]` of the images described by `grids` (`[t, h, w]` in
    /// patches each).
    pub fn forward(&self, pixel_values: Tensor<2>, grids: &[[usize; 3]]) -> Result<VisionOutput, InputError> {
        let [patches, patch_len] = pixel_values.dims();
        self.check_inputs(patches, patch_len, grids)?;
        let device = pixel_values.device();
        let v = &self.config;
        let positions = self.patch_positions(grids);
        let mut x = self.patch_embed.proj.forward(pixel_values)
            + self.position_embeddings(&positions, grids, &device);
        let head_dim = v.hidden_size / v.num_heads;
        let (cos, sin) = vision_cos_sin(&positions, v.rope_theta, head_dim, &device);
        let segments: Vec<usize> =
            grids.iter().flat_map(|&[t, h, w]| std::iter::repeat_n(h * w, t)).collect();
        let mut deepstack = Vec::new();
        for (i, block) in self.blocks.iter().enumerate() {
            x = self.block_forward(block, x, &cos, &sin, &segments);
            if let Some(level) = v.deepstack_visual_indexes.iter().position(|&b| b == i) {
                deepstack.push(self.deepstack_merger_list[level].forward(x.clone()));
            }
        }
        Ok(VisionOutput { embeds: self.merger.forward(x), deepstack })
    }

    fn block_forward(
        &self,
        block: &VisionBlock,
        x: Tensor<2>,
        cos: &Tensor<3>,
        sin: &Tensor<3>,
        segments: &[usize],
    ) -> Tensor<2> {
        let v = &self.config;
        let [n, hidden] = x.dims();
        let (heads, head_dim) = (v.num_heads, hidden / v.num_heads);
        let qkv = block.attn.qkv.forward(block.norm1.forward(x.clone())).reshape([n, 3, heads, head_dim]);
        let part = |i: usize| qkv.clone().narrow(1, i, 1).reshape([n, heads, head_dim]);
        let q = apply_rotary(part(0), cos.clone(), sin.clone());
        let k = apply_rotary(part(1), cos.clone(), sin.clone());
        let value = part(2);
        // Attention within each segment; a run of consecutive segments of one length is one
        // batched call, `[run, heads, len, head_dim]`.
        let mut outputs = Vec::new();
        let mut start = 0;
        for (len, run) in equal_runs(segments) {
            let seg = |t: &Tensor<3>| {
                t.clone().narrow(0, start, run * len).reshape([run, len, heads, head_dim]).swap_dims(1, 2)
            };
            let out = attention(seg(&q), seg(&k), seg(&value), None, (head_dim as f64).powf(-0.5));
            outputs.push(out.swap_dims(1, 2).reshape([run * len, hidden]));
            start += run * len;
        }
        let attended = if outputs.len() == 1 { outputs.remove(0) } else { Tensor::cat(outputs, 0) };
        let x = x + block.attn.proj.forward(attended);
        let h = block
            .mlp
            .linear_fc2
            .forward(gelu_tanh(block.mlp.linear_fc1.forward(block.norm2.forward(x.clone()))));
        x + h
    }
}

/// `(length, count)` of each run of equal consecutive lengths, in order.
fn equal_runs(lengths: &[usize]) -> Vec<(usize, usize)> {
    let mut runs: Vec<(usize, usize)> = Vec::new();
    for &len in lengths {
        match runs.last_mut() {
            Some((l, count)) if *l == len => *count += 1,
            _ => runs.push((len, 1)),
        }
    }
    runs
}

#[cfg(test)]
mod tests {
    use super::equal_runs;

    #[test]
    fn equal_runs_groups_consecutive_lengths_only() {
        assert_eq!(equal_runs(&[]), []);
        assert_eq!(equal_runs(&[4, 4, 4]), [(4, 3)]);
        assert_eq!(equal_runs(&[4, 4, 9, 4, 9, 9]), [(4, 2), (9, 1), (4, 1), (9, 2)]);
    }
}
