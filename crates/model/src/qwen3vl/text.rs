//! The text decoder (transformers' `Qwen3VLTextModel`): token embedding, pre-norm decoder layers
//! (RMSNorm; GQA attention with per-head RMSNorm on q and k before multimodal RoPE; SwiGLU MLP),
//! DeepStack additions at visual positions after the first layers, final norm. A KV cache makes
//! incremental decoding a continuation of the same computation.

use burn::nn::{Embedding, EmbeddingConfig, Initializer, Linear};
use burn::prelude::*;

use super::config::TextConfig;
use super::layers::{RmsNorm, apply_rotary, attention, linear, repeat_kv};
use super::rope::text_cos_sin;
use crate::swiglu::swiglu;

#[derive(Module, Debug)]
pub struct TextAttention {
    pub q_proj: Linear,
    pub k_proj: Linear,
    pub v_proj: Linear,
    pub o_proj: Linear,
    pub q_norm: RmsNorm,
    pub k_norm: RmsNorm,
}

#[derive(Module, Debug)]
pub struct TextMlp {
    pub gate_proj: Linear,
    pub up_proj: Linear,
    pub down_proj: Linear,
}

#[derive(Module, Debug)]
pub struct DecoderLayer {
    pub self_attn: TextAttention,
    pub mlp: TextMlp,
    pub input_layernorm: RmsNorm,
    pub post_attention_layernorm: RmsNorm,
}

#[derive(Module, Debug)]
pub struct TextModel {
    pub embed_tokens: Embedding,
    pub layers: Vec<DecoderLayer>,
    pub norm: RmsNorm,
    #[module(skip)]
    pub config: TextConfig,
}

/// Keys and values of every layer so far, `[B, H_kv, S_past, head_dim]` each.
#[derive(Debug, Clone, Default)]
pub struct KvCache {
    layers: Vec<(Tensor<4>, Tensor<4>)>,
}

impl KvCache {
    pub fn new() -> Self {
        Self::default()
    }

    /// Tokens held.
    pub fn len(&self) -> usize {
        self.layers.first().map_or(0, |(k, _)| k.dims()[2])
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Appends this step's `k`, `v` for `layer` and returns the whole history.
    fn extend(&mut self, layer: usize, k: Tensor<4>, v: Tensor<4>) -> (Tensor<4>, Tensor<4>) {
        if layer == self.layers.len() {
            self.layers.push((k.clone(), v.clone()));
            return (k, v);
        }
        let (past_k, past_v) = &self.layers[layer];
        let k = Tensor::cat(vec![past_k.clone(), k], 2);
        let v = Tensor::cat(vec![past_v.clone(), v], 2);
        self.layers[layer] = (k.clone(), v.clone());
        (k, v)
    }
}

/// What DeepStack adds after the first decoder layers: at the rows `positions` of the flattened
/// `[B·S]` sequence, `embeds[i]` `[n_visual, hidden]` after layer `i`.
#[derive(Debug, Clone)]
pub struct DeepStackInput {
    pub positions: Vec<usize>,
    pub embeds: Vec<Tensor<2>>,
}

/// Rows `positions` of a `[rows, hidden]` zero tensor replaced by `values` (one per position).
pub fn scatter_rows(values: Tensor<2>, positions: &[usize], rows: usize) -> Tensor<2> {
    let [n, hidden] = values.dims();
    let device = values.device();
    let mut map = vec![n as i64; rows];
    for (k, &p) in positions.iter().enumerate() {
        map[p] = k as i64;
    }
    let padded = Tensor::cat(vec![values, Tensor::zeros([1, hidden], &device)], 0);
    padded.select(0, Tensor::<1, Int>::from_data(TensorData::new(map, [rows]), &device))
}

impl TextModel {
    pub fn new(config: &TextConfig, device: &Device) -> Self {
        let c = config;
        let (q, kv) = (c.num_attention_heads * c.head_dim, c.num_key_value_heads * c.head_dim);
        let layers = (0..c.num_hidden_layers)
            .map(|_| DecoderLayer {
                self_attn: TextAttention {
                    q_proj: linear(c.hidden_size, q, c.attention_bias, device),
                    k_proj: linear(c.hidden_size, kv, c.attention_bias, device),
                    v_proj: linear(c.hidden_size, kv, c.attention_bias, device),
                    o_proj: linear(q, c.hidden_size, c.attention_bias, device),
                    q_norm: RmsNorm::new(c.head_dim, c.rms_norm_eps, device),
                    k_norm: RmsNorm::new(c.head_dim, c.rms_norm_eps, device),
                },
                mlp: TextMlp {
                    gate_proj: linear(c.hidden_size, c.intermediate_size, false, device),
                    up_proj: linear(c.hidden_size, c.intermediate_size, false, device),
                    down_proj: linear(c.intermediate_size, c.hidden_size, false, device),
                },
                input_layernorm: RmsNorm::new(c.hidden_size, c.rms_norm_eps, device),
                post_attention_layernorm: RmsNorm::new(c.hidden_size, c.rms_norm_eps, device),
            })
            .collect();
        Self {
            // HF's `initializer_range` (0.02): burn's default N(0, 1) makes tied logits enormous.
            embed_tokens: EmbeddingConfig::new(c.vocab_size, c.hidden_size)
                .with_initializer(Initializer::Normal { mean: 0.0, std: 0.02 })
                .init(device),
            layers,
            norm: RmsNorm::new(c.hidden_size, c.rms_norm_eps, device),
            config: config.clone(),
        }
    }

    /// Token embeddings `[B, S, hidden]` of ids `[B, S]`.
    pub fn embed(&self, ids: Tensor<2, Int>) -> Tensor<3> {
        self.embed_tokens.forward(ids)
    }

    /// Runs the decoder on `embeds` `[B, S, hidden]` at multimodal `positions` `[3][B][S]`.
    /// With `cache`, the new tokens attend to the cached ones and are appended. `mask`, when
    /// given, replaces the causal mask: an additive `[B or 1, 1, S, S_past + S]` bias (0 = may
    /// attend, −∞ = may not). Returns the final-normed hidden states `[B, S, hidden]`.
    pub fn forward(
        &self,
        embeds: Tensor<3>,
        positions: &[Vec<Vec<i64>>; 3],
        mut cache: Option<&mut KvCache>,
        deepstack: Option<&DeepStackInput>,
        mask: Option<Tensor<4>>,
    ) -> Tensor<3> {
        let c = &self.config;
        let [b, s, hidden] = embeds.dims();
        let device = embeds.device();
        let past = cache.as_ref().map_or(0, |c| c.len());
        let (cos, sin) =
            text_cos_sin(positions, c.rope_theta, c.head_dim, c.mrope_section, c.mrope_interleaved, &device);
        let mask = mask.or_else(|| (s > 1).then(|| causal_mask(s, past, &device)));
        let mut x = embeds;
        for (i, layer) in self.layers.iter().enumerate() {
            let h = layer.input_layernorm.forward(x.clone());
            let attn = self.attention(
                &layer.self_attn,
                h,
                &cos,
                &sin,
                cache.as_deref_mut().map(|c| (c, i)),
                mask.clone(),
            );
            x = x + attn;
            let h = layer.post_attention_layernorm.forward(x.clone());
            let m = &layer.mlp;
            x = x + m.down_proj.forward(swiglu(m.gate_proj.forward(h.clone()), m.up_proj.forward(h)));
            if let Some(ds) = deepstack
                && let Some(embeds) = ds.embeds.get(i)
            {
                let added = scatter_rows(embeds.clone(), &ds.positions, b * s).reshape([b, s, hidden]);
                x = x + added;
            }
        }
        self.norm.forward(x)
    }

    fn attention(
        &self,
        a: &TextAttention,
        h: Tensor<3>,
        cos: &Tensor<4>,
        sin: &Tensor<4>,
        cache: Option<(&mut KvCache, usize)>,
        mask: Option<Tensor<4>>,
    ) -> Tensor<3> {
        let c = &self.config;
        let [b, s, _] = h.dims();
        let (heads, kv_heads, d) = (c.num_attention_heads, c.num_key_value_heads, c.head_dim);
        let split = |t: Tensor<3>, n: usize| t.reshape([b, s, n, d]);
        let q = a.q_norm.forward(split(a.q_proj.forward(h.clone()), heads)).swap_dims(1, 2);
        let k = a.k_norm.forward(split(a.k_proj.forward(h.clone()), kv_heads)).swap_dims(1, 2);
        let v = split(a.v_proj.forward(h), kv_heads).swap_dims(1, 2);
        let q = apply_rotary(q, cos.clone(), sin.clone());
        let k = apply_rotary(k, cos.clone(), sin.clone());
        let (k, v) = match cache {
            Some((cache, layer)) => cache.extend(layer, k, v),
            None => (k, v),
        };
        let groups = heads / kv_heads;
        let out = attention(q, repeat_kv(k, groups), repeat_kv(v, groups), mask, (d as f64).powf(-0.5));
        a.o_proj.forward(out.swap_dims(1, 2).reshape([b, s, heads * d]))
    }
}

/// Additive causal mask `[1, 1, S, past + S]`: query `i` sees keys `j ≤ past + i`.
pub fn causal_mask(s: usize, past: usize, device: &Device) -> Tensor<4> {
    let total = past + s;
    let values: Vec<f32> = (0..s)
        .flat_map(|i| (0..total).map(move |j| if j <= past + i { 0.0 } else { f32::NEG_INFINITY }))
        .collect();
    Tensor::from_data(TensorData::new(values, [1, 1, s, total]), device)
}
