//! Qwen3-VL's `config.json` (transformers' `Qwen3VLConfig`): the fields the model needs, read
//! from a real HF model directory. Fields the port does not use are ignored; missing required
//! fields and values the port cannot run are errors naming the key.

use std::path::Path;

use serde::{Deserialize, Serialize};
use serde_json::Value;

use super::error::LoadError;

/// The text decoder (`text_config`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TextConfig {
    pub vocab_size: usize,
    pub hidden_size: usize,
    pub intermediate_size: usize,
    pub num_hidden_layers: usize,
    pub num_attention_heads: usize,
    pub num_key_value_heads: usize,
    pub head_dim: usize,
    pub rms_norm_eps: f64,
    pub attention_bias: bool,
    pub rope_theta: f64,
    /// Frequencies given to the t / h / w axes; sums to `head_dim / 2`.
    pub mrope_section: [usize; 3],
    /// Qwen3-VL interleaves the axes (`THWTHW…TT`); Qwen2-VL used contiguous sections.
    pub mrope_interleaved: bool,
}

/// The vision encoder (`vision_config`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct VisionConfig {
    pub depth: usize,
    pub hidden_size: usize,
    pub intermediate_size: usize,
    pub num_heads: usize,
    pub in_channels: usize,
    pub patch_size: usize,
    pub temporal_patch_size: usize,
    pub spatial_merge_size: usize,
    /// The merger's output width, the text decoder's `hidden_size`.
    pub out_hidden_size: usize,
    /// Learned position embeddings: a square grid of this many.
    pub num_position_embeddings: usize,
    /// Vision blocks whose outputs feed the DeepStack mergers, in order.
    pub deepstack_visual_indexes: Vec<usize>,
    pub rope_theta: f64,
}

/// The whole model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Qwen3VlConfig {
    pub text: TextConfig,
    pub vision: VisionConfig,
    pub image_token_id: u32,
    pub video_token_id: u32,
    pub vision_start_token_id: u32,
    pub vision_end_token_id: u32,
    pub tie_word_embeddings: bool,
}

struct Fields<'a> {
    value: &'a Value,
    prefix: &'a str,
}

impl Fields<'_> {
    fn key(&self, name: &str) -> String {
        if self.prefix.is_empty() { name.to_owned() } else { format!("{}.{name}", self.prefix) }
    }

    fn get(&self, name: &str) -> Option<&Value> {
        self.value.get(name).filter(|v| !v.is_null())
    }

    fn usize(&self, name: &str) -> Result<usize, String> {
        let v = self.get(name).ok_or_else(|| format!("key `{}` is missing", self.key(name)))?;
        v.as_u64()
            .map(|n| n as usize)
            .ok_or_else(|| format!("key `{}`: expected a non-negative integer, got {v}", self.key(name)))
    }

    fn usize_or(&self, name: &str, default: usize) -> Result<usize, String> {
        if self.get(name).is_some() { self.usize(name) } else { Ok(default) }
    }

    fn f64_or(&self, name: &str, default: f64) -> Result<f64, String> {
        match self.get(name) {
            None => Ok(default),
            Some(v) => {
                v.as_f64().ok_or_else(|| format!("key `{}`: expected a number, got {v}", self.key(name)))
            }
        }
    }

    fn bool_or(&self, name: &str, default: bool) -> Result<bool, String> {
        match self.get(name) {
            None => Ok(default),
            Some(v) => v
                .as_bool()
                .ok_or_else(|| format!("key `{}`: expected true or false, got {v}", self.key(name))),
        }
    }

    fn str_or<'b>(&'b self, name: &str, default: &'b str) -> Result<&'b str, String> {
        match self.get(name) {
            None => Ok(default),
            Some(v) => {
                v.as_str().ok_or_else(|| format!("key `{}`: expected a string, got {v}", self.key(name)))
            }
        }
    }

    fn usizes(&self, name: &str) -> Result<Option<Vec<usize>>, String> {
        let Some(v) = self.get(name) else { return Ok(None) };
        let bad = || format!("key `{}`: expected a list of non-negative integers, got {v}", self.key(name));
        let items = v.as_array().ok_or_else(bad)?;
        items
            .iter()
            .map(|i| i.as_u64().map(|n| n as usize).ok_or_else(bad))
            .collect::<Result<_, _>>()
            .map(Some)
    }
}

/// `rope_parameters` (transformers ≥ 5) or `rope_scaling` + `rope_theta` (the released
/// checkpoints' config.json).
fn rope(text: &Fields) -> Result<(f64, [usize; 3], bool), String> {
    let (table, key) = match (text.get("rope_parameters"), text.get("rope_scaling")) {
        (Some(p), _) => (p, "rope_parameters"),
        (None, Some(s)) => (s, "rope_scaling"),
        (None, None) => return Err(format!("key `{}` is missing", text.key("rope_parameters"))),
    };
    let prefix = text.key(key);
    let rope = Fields { value: table, prefix: &prefix };
    let kind = rope.str_or("rope_type", rope.str_or("type", "default")?)?;
    if kind != "default" && kind != "mrope" {
        return Err(format!(
            "key `{}`: rope type {kind:?} is not supported (expected \"default\")",
            rope.key("rope_type")
        ));
    }
    let theta = match rope.get("rope_theta") {
        Some(_) => rope.f64_or("rope_theta", 0.0)?,
        None => text.f64_or("rope_theta", 5_000_000.0)?,
    };
    let section = rope.usizes("mrope_section")?.unwrap_or_else(|| vec![24, 20, 20]);
    let section: [usize; 3] = section.try_into().map_err(|s: Vec<usize>| {
        format!("key `{}`: expected 3 sections (t, h, w), got {s:?}", rope.key("mrope_section"))
    })?;
    Ok((theta, section, rope.bool_or("mrope_interleaved", true)?))
}

impl Qwen3VlConfig {
    /// Reads `config.json`.
    pub fn load(path: &Path) -> Result<Self, LoadError> {
        let text = std::fs::read_to_string(path).map_err(|e| LoadError::io(path, e))?;
        let value: Value = serde_json::from_str(&text)
            .map_err(|e| LoadError::config(path, format!("malformed JSON: {e}")))?;
        Self::from_json(&value).map_err(|message| LoadError::config(path, message))
    }

    /// Parses an HF `Qwen3VLConfig` JSON object.
    pub fn from_json(value: &Value) -> Result<Self, String> {
        let top = Fields { value, prefix: "" };
        let text_value = top.get("text_config").ok_or("key `text_config` is missing")?;
        let vision_value = top.get("vision_config").ok_or("key `vision_config` is missing")?;
        let t = Fields { value: text_value, prefix: "text_config" };
        let v = Fields { value: vision_value, prefix: "vision_config" };
        let act = t.str_or("hidden_act", "silu")?;
        if act != "silu" {
            return Err(format!(
                "key `text_config.hidden_act`: {act:?} is not supported (expected \"silu\")"
            ));
        }
        let vision_act = v.str_or("hidden_act", "gelu_pytorch_tanh")?;
        if vision_act != "gelu_pytorch_tanh" {
            return Err(format!(
                "key `vision_config.hidden_act`: {vision_act:?} is not supported (expected \"gelu_pytorch_tanh\")"
            ));
        }
        let heads = t.usize("num_attention_heads")?;
        let hidden = t.usize("hidden_size")?;
        let (rope_theta, mrope_section, mrope_interleaved) = rope(&t)?;
        let text = TextConfig {
            vocab_size: t.usize("vocab_size")?,
            hidden_size: hidden,
            intermediate_size: t.usize("intermediate_size")?,
            num_hidden_layers: t.usize("num_hidden_layers")?,
            num_attention_heads: heads,
            num_key_value_heads: t.usize_or("num_key_value_heads", heads)?,
            head_dim: t.usize_or("head_dim", hidden / heads.max(1))?,
            rms_norm_eps: t.f64_or("rms_norm_eps", 1e-6)?,
            attention_bias: t.bool_or("attention_bias", false)?,
            rope_theta,
            mrope_section,
            mrope_interleaved,
        };
        let vision_rope = match v.get("rope_parameters") {
            Some(p) => {
                Fields { value: p, prefix: "vision_config.rope_parameters" }.f64_or("rope_theta", 10_000.0)?
            }
            None => 10_000.0,
        };
        let vision = VisionConfig {
            depth: v.usize("depth")?,
            hidden_size: v.usize("hidden_size")?,
            intermediate_size: v.usize("intermediate_size")?,
            num_heads: v.usize("num_heads")?,
            in_channels: v.usize_or("in_channels", 3)?,
            patch_size: v.usize_or("patch_size", 16)?,
            temporal_patch_size: v.usize_or("temporal_patch_size", 2)?,
            spatial_merge_size: v.usize_or("spatial_merge_size", 2)?,
            out_hidden_size: v.usize("out_hidden_size")?,
            num_position_embeddings: v.usize_or("num_position_embeddings", 2304)?,
            deepstack_visual_indexes: v.usizes("deepstack_visual_indexes")?.unwrap_or_default(),
            rope_theta: vision_rope,
        };
        let token = |name: &str, default: usize| top.usize_or(name, default).map(|n| n as u32);
        let config = Self {
            text,
            vision,
            image_token_id: token("image_token_id", 151_655)?,
            video_token_id: token("video_token_id", 151_656)?,
            vision_start_token_id: token("vision_start_token_id", 151_652)?,
            vision_end_token_id: token("vision_end_token_id", 151_653)?,
            tie_word_embeddings: top
                .bool_or("tie_word_embeddings", t.bool_or("tie_word_embeddings", false)?)?,
        };
        config.check()?;
        Ok(config)
    }

    /// Consistency the model relies on.
    pub fn check(&self) -> Result<(), String> {
        let t = &self.text;
        let v = &self.vision;
        let positive = [
            ("text_config.vocab_size", t.vocab_size),
            ("text_config.hidden_size", t.hidden_size),
            ("text_config.num_hidden_layers", t.num_hidden_layers),
            ("text_config.num_attention_heads", t.num_attention_heads),
            ("text_config.num_key_value_heads", t.num_key_value_heads),
            ("text_config.head_dim", t.head_dim),
            ("vision_config.hidden_size", v.hidden_size),
            ("vision_config.num_heads", v.num_heads),
            ("vision_config.patch_size", v.patch_size),
            ("vision_config.temporal_patch_size", v.temporal_patch_size),
            ("vision_config.spatial_merge_size", v.spatial_merge_size),
        ];
        for (key, n) in positive {
            if n == 0 {
                return Err(format!("key `{key}`: expected at least 1"));
            }
        }
        if !t.num_attention_heads.is_multiple_of(t.num_key_value_heads) {
            return Err(format!(
                "key `text_config.num_key_value_heads`: {} does not divide num_attention_heads = {}",
                t.num_key_value_heads, t.num_attention_heads
            ));
        }
        if !t.head_dim.is_multiple_of(2) || t.mrope_section.iter().sum::<usize>() != t.head_dim / 2 {
            return Err(format!(
                "key `text_config.rope_parameters.mrope_section`: {:?} must sum to head_dim / 2 = {}",
                t.mrope_section,
                t.head_dim / 2
            ));
        }
        if !v.hidden_size.is_multiple_of(v.num_heads) || !(v.hidden_size / v.num_heads).is_multiple_of(4) {
            return Err(format!(
                "key `vision_config.num_heads`: hidden_size {} / num_heads {} must be a multiple of 4",
                v.hidden_size, v.num_heads
            ));
        }
        let side = (v.num_position_embeddings as f64).sqrt().round() as usize;
        if side * side != v.num_position_embeddings {
            return Err(format!(
                "key `vision_config.num_position_embeddings`: {} is not a square",
                v.num_position_embeddings
            ));
        }
        if v.out_hidden_size != t.hidden_size {
            return Err(format!(
                "key `vision_config.out_hidden_size`: {} differs from text_config.hidden_size = {}",
                v.out_hidden_size, t.hidden_size
            ));
        }
        if let Some(&i) = v.deepstack_visual_indexes.iter().find(|&&i| i >= v.depth) {
            return Err(format!(
                "key `vision_config.deepstack_visual_indexes`: block {i} >= depth {}",
                v.depth
            ));
        }
        if v.deepstack_visual_indexes.len() > t.num_hidden_layers {
            return Err(
                "key `vision_config.deepstack_visual_indexes`: more DeepStack levels than decoder layers"
                    .into(),
            );
        }
        Ok(())
    }

    /// Side of the learned position-embedding grid.
    pub fn position_grid_side(&self) -> usize {
        (self.vision.num_position_embeddings as f64).sqrt().round() as usize
    }

    /// The HF `config.json` form that `from_json` reads back to the same config.
    pub fn to_json(&self) -> Value {
        let (t, v) = (&self.text, &self.vision);
        serde_json::json!({
            "model_type": "qwen3_vl",
            "image_token_id": self.image_token_id,
            "video_token_id": self.video_token_id,
            "vision_start_token_id": self.vision_start_token_id,
            "vision_end_token_id": self.vision_end_token_id,
            "tie_word_embeddings": self.tie_word_embeddings,
            "text_config": {
                "vocab_size": t.vocab_size, "hidden_size": t.hidden_size, "intermediate_size": t.intermediate_size,
                "num_hidden_layers": t.num_hidden_layers, "num_attention_heads": t.num_attention_heads,
                "num_key_value_heads": t.num_key_value_heads, "head_dim": t.head_dim, "rms_norm_eps": t.rms_norm_eps,
                "attention_bias": t.attention_bias, "rope_theta": t.rope_theta,
                "rope_scaling": {"mrope_section": t.mrope_section, "mrope_interleaved": t.mrope_interleaved}
            },
            "vision_config": {
                "depth": v.depth, "hidden_size": v.hidden_size, "intermediate_size": v.intermediate_size,
                "num_heads": v.num_heads, "in_channels": v.in_channels, "patch_size": v.patch_size,
                "temporal_patch_size": v.temporal_patch_size, "spatial_merge_size": v.spatial_merge_size,
                "out_hidden_size": v.out_hidden_size, "num_position_embeddings": v.num_position_embeddings,
                "deepstack_visual_indexes": v.deepstack_visual_indexes,
                "rope_parameters": {"rope_theta": v.rope_theta}
            }
        })
    }

    /// `C · T · P · P`: the length of one row of `pixel_values`.
    pub fn patch_len(&self) -> usize {
        let v = &self.vision;
        v.in_channels * v.temporal_patch_size * v.patch_size * v.patch_size
    }
}
