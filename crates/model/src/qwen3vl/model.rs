//! `Qwen3VLForConditionalGeneration`: the vision encoder, the text decoder, the LM head (tied to
//! the token embedding or not), image and video splicing at their placeholder tokens, DeepStack,
//! multimodal positions, and KV-cached generation.

use burn::nn::Linear;
use burn::prelude::*;
use data::rng::Rng;

use super::config::Qwen3VlConfig;
use super::error::InputError;
use super::layers::linear;
use super::position::{RopeIndex, VisualTokens, continuation, rope_index};
use super::text::{DeepStackInput, KvCache, TextModel};
use super::vision::{VisionModel, VisionOutput};

/// `model.*` of the HF checkpoint.
#[derive(Module, Debug)]
pub struct Qwen3VlModel {
    pub visual: VisionModel,
    pub language_model: TextModel,
}

#[derive(Module, Debug)]
pub struct Qwen3Vl {
    pub model: Qwen3VlModel,
    /// Absent when `tie_word_embeddings`: the logits use the token embedding.
    pub lm_head: Option<Linear>,
    #[module(skip)]
    pub config: Qwen3VlConfig,
}

/// Preprocessed images or video frames: `pixel_values` `[N, C·T·P·P]` and one `[t, h, w]` grid
/// (in patches) per image or video.
#[derive(Debug, Clone)]
pub struct Visual {
    pub pixel_values: Tensor<2>,
    pub grids: Vec<[usize; 3]>,
}

/// A prompt made ready for the decoder.
#[derive(Debug, Clone)]
pub struct Prepared {
    /// `[B, S, hidden]`, visual features at their placeholder tokens.
    pub embeds: Tensor<3>,
    pub rope: RopeIndex,
    pub deepstack: Option<DeepStackInput>,
}

/// How the next token is chosen.
#[derive(Debug, Clone, PartialEq)]
pub enum Sampling {
    Greedy,
    /// Softmax at `temperature` over the `top_k` most likely tokens (0 = all) within nucleus
    /// `top_p`, drawn with a generator seeded by `seed`.
    Sample {
        temperature: f64,
        top_k: usize,
        top_p: f64,
        seed: u64,
    },
}

#[derive(Debug, Clone, PartialEq)]
pub struct GenerateOptions {
    pub max_new_tokens: usize,
    /// Generation ends after emitting one of these (it is included in the output).
    pub stop_tokens: Vec<u32>,
    pub sampling: Sampling,
}

impl Qwen3Vl {
    /// A randomly initialised model of `config`.
    pub fn new(config: &Qwen3VlConfig, device: &Device) -> Self {
        let t = &config.text;
        Self {
            model: Qwen3VlModel {
                visual: VisionModel::new(config, device),
                language_model: TextModel::new(t, device),
            },
            lm_head: (!config.tie_word_embeddings)
                .then(|| linear(t.hidden_size, t.vocab_size, false, device)),
            config: config.clone(),
        }
    }

    fn visual_tokens(&self) -> VisualTokens {
        VisualTokens {
            image_token_id: self.config.image_token_id,
            video_token_id: self.config.video_token_id,
            spatial_merge_size: self.config.vision.spatial_merge_size,
        }
    }

    /// Embeds `ids` `[B][S]` (equal lengths), encodes and splices `images` and `videos` at their
    /// placeholder tokens, and computes positions and the DeepStack input.
    pub fn prepare(
        &self,
        ids: &[Vec<u32>],
        images: Option<&Visual>,
        videos: Option<&Visual>,
    ) -> Result<Prepared, InputError> {
        let b = ids.len();
        let s = ids.first().map_or(0, Vec::len);
        if b == 0 || s == 0 || ids.iter().any(|r| r.len() != s) {
            return Err(InputError::tokens(
                "input_ids: expected one or more rows of the same non-zero length",
            ));
        }
        let vocab = self.config.text.vocab_size;
        if let Some(&bad) = ids.iter().flatten().find(|&&id| id as usize >= vocab) {
            return Err(InputError::tokens(format!(
                "input_ids: token {bad} is outside the vocabulary of {vocab}"
            )));
        }
        let device = self.device();
        let flat: Vec<i64> = ids.iter().flatten().map(|&i| i64::from(i)).collect();
        let embeds =
            self.model.language_model.embed(Tensor::from_data(TensorData::new(flat, [b, s]), &device));
        let rope = rope_index(
            ids,
            images.map_or(&[][..], |v| &v.grids[..]),
            videos.map_or(&[][..], |v| &v.grids[..]),
            self.visual_tokens(),
        )?;
        let encode = |v: Option<&Visual>| -> Result<Option<VisionOutput>, InputError> {
            v.map(|v| self.model.visual.forward(v.pixel_values.clone(), &v.grids)).transpose()
        };
        let (image_out, video_out) = (encode(images)?, encode(videos)?);
        let positions_of = |token: u32| -> Vec<usize> {
            ids.iter().flatten().enumerate().filter(|&(_, &id)| id == token).map(|(i, _)| i).collect()
        };
        let image_rows = positions_of(self.config.image_token_id);
        let video_rows = positions_of(self.config.video_token_id);
        let count = |out: &Option<VisionOutput>| out.as_ref().map_or(0, |o| o.embeds.dims()[0]);
        for (name, rows, features) in
            [("image", &image_rows, count(&image_out)), ("video", &video_rows, count(&video_out))]
        {
            if rows.len() != features {
                return Err(InputError::tokens(format!(
                    "{} {name} tokens in input_ids but {features} {name} features",
                    rows.len()
                )));
            }
        }
        if image_out.is_none() && video_out.is_none() {
            return Ok(Prepared { embeds, rope, deepstack: None });
        }
        // Sequence rows (of the flattened [B·S]) → feature rows of cat(images, videos).
        let hidden = self.config.text.hidden_size;
        let mut visual: Vec<(usize, usize)> = image_rows.iter().enumerate().map(|(k, &r)| (r, k)).collect();
        visual.extend(video_rows.iter().enumerate().map(|(k, &r)| (r, image_rows.len() + k)));
        visual.sort_unstable();
        let positions: Vec<usize> = visual.iter().map(|&(r, _)| r).collect();
        let order = Tensor::<1, Int>::from_data(
            TensorData::new(visual.iter().map(|&(_, k)| k as i64).collect::<Vec<_>>(), [visual.len()]),
            &device,
        );
        let joined = |pick: &dyn Fn(&VisionOutput) -> Tensor<2>| -> Tensor<2> {
            let parts: Vec<Tensor<2>> = [&image_out, &video_out].into_iter().flatten().map(pick).collect();
            Tensor::cat(parts, 0).select(0, order.clone())
        };
        let features = joined(&|o| o.embeds.clone());
        let mask_values: Vec<f32> = {
            let mut m = vec![1.0f32; b * s];
            positions.iter().for_each(|&p| m[p] = 0.0);
            m
        };
        let keep = Tensor::<2>::from_data(TensorData::new(mask_values, [b * s, 1]), &device);
        let spliced =
            embeds.reshape([b * s, hidden]) * keep + super::text::scatter_rows(features, &positions, b * s);
        let levels =
            [&image_out, &video_out].into_iter().flatten().map(|o| o.deepstack.len()).max().unwrap_or(0);
        let deepstack = (levels > 0).then(|| DeepStackInput {
            positions: positions.clone(),
            embeds: (0..levels).map(|l| joined(&|o| o.deepstack[l].clone())).collect(),
        });
        Ok(Prepared { embeds: spliced.reshape([b, s, hidden]), rope, deepstack })
    }

    fn device(&self) -> Device {
        self.model.language_model.embed_tokens.weight.val().device()
    }

    /// Logits `[B, S, vocab]` of final hidden states `[B, S, hidden]`.
    pub fn logits(&self, hidden: Tensor<3>) -> Tensor<3> {
        match &self.lm_head {
            Some(head) => head.forward(hidden),
            None => {
                let embedding = self.model.language_model.embed_tokens.weight.val();
                hidden.matmul(embedding.transpose().unsqueeze_dim::<3>(0))
            }
        }
    }

    /// Full forward: logits `[B, S, vocab]`.
    pub fn forward(
        &self,
        ids: &[Vec<u32>],
        images: Option<&Visual>,
        videos: Option<&Visual>,
    ) -> Result<Tensor<3>, InputError> {
        let p = self.prepare(ids, images, videos)?;
        let hidden =
            self.model.language_model.forward(p.embeds, &p.rope.positions, None, p.deepstack.as_ref(), None);
        Ok(self.logits(hidden))
    }

    /// Generates up to `options.max_new_tokens` tokens after the prompt `ids` (one row), the
    /// prompt run once and every new token a KV-cached continuation.
    pub fn generate(
        &self,
        ids: &[u32],
        images: Option<&Visual>,
        videos: Option<&Visual>,
        options: &GenerateOptions,
    ) -> Result<Vec<u32>, InputError> {
        let rows = [ids.to_vec()];
        let p = self.prepare(&rows, images, videos)?;
        let text = &self.model.language_model;
        let mut cache = KvCache::new();
        let mut hidden =
            text.forward(p.embeds, &p.rope.positions, Some(&mut cache), p.deepstack.as_ref(), None);
        let mut rng = match options.sampling {
            Sampling::Sample { seed, .. } => Some(Rng::new(seed)),
            Sampling::Greedy => None,
        };
        let device = self.device();
        let mut out = Vec::new();
        while out.len() < options.max_new_tokens {
            let s = hidden.dims()[1];
            let last = self.logits(hidden.narrow(1, s - 1, 1));
            let scores: Vec<f32> = last.into_data().convert::<f32>().try_to_vec::<f32>().expect("f32 logits");
            let next = choose(&scores, &options.sampling, rng.as_mut());
            out.push(next);
            if options.stop_tokens.contains(&next) {
                break;
            }
            let embeds =
                text.embed(Tensor::from_data(TensorData::new(vec![i64::from(next)], [1, 1]), &device));
            let positions = continuation(cache.len(), 1, &p.rope.deltas);
            hidden = text.forward(embeds, &positions, Some(&mut cache), None, None);
        }
        Ok(out)
    }
}

/// The next token from one row of logits.
pub fn choose(scores: &[f32], sampling: &Sampling, rng: Option<&mut Rng>) -> u32 {
    let argmax = || {
        // First maximum, as torch.argmax.
        let mut best = 0;
        for (i, &s) in scores.iter().enumerate() {
            if s > scores[best] {
                best = i;
            }
        }
        best as u32
    };
    let (Sampling::Sample { temperature, top_k, top_p, .. }, Some(rng)) = (sampling, rng) else {
        return argmax();
    };
    if *temperature <= 0.0 {
        return argmax();
    }
    let mut order: Vec<usize> = (0..scores.len()).collect();
    order.sort_by(|&a, &b| scores[b].total_cmp(&scores[a]).then(a.cmp(&b)));
    if *top_k > 0 {
        order.truncate(*top_k);
    }
    let top = f64::from(scores[order[0]]);
    let weights: Vec<f64> =
        order.iter().map(|&i| ((f64::from(scores[i]) - top) / temperature).exp()).collect();
    let total: f64 = weights.iter().sum();
    let mut kept = 0;
    let mut mass = 0.0;
    for w in &weights {
        kept += 1;
        mass += w / total;
        if mass >= *top_p {
            break;
        }
    }
    let kept_total: f64 = weights[..kept].iter().sum();
    let mut draw = rng.unit() * kept_total;
    for (k, w) in weights[..kept].iter().enumerate() {
        draw -= w;
        if draw <= 0.0 {
            return order[k] as u32;
        }
    }
    order[kept - 1] as u32
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn greedy_takes_the_first_maximum_and_sampling_respects_top_k() {
        assert_eq!(choose(&[0.1, 3.0, 3.0, -1.0], &Sampling::Greedy, None), 1);
        let sampling = Sampling::Sample { temperature: 1.0, top_k: 2, top_p: 1.0, seed: 1 };
        let mut rng = Rng::new(4);
        let mut seen = [0usize; 4];
        for _ in 0..400 {
            seen[choose(&[0.0, 2.0, 1.9, 1.8], &sampling, Some(&mut rng)) as usize] += 1;
        }
        assert_eq!(seen[0] + seen[3], 0, "only the two most likely tokens: {seen:?}");
        assert!(seen[1] > 150 && seen[2] > 150, "{seen:?}");
        // A small nucleus keeps only the most likely token.
        let nucleus = Sampling::Sample { temperature: 1.0, top_k: 0, top_p: 0.1, seed: 1 };
        assert_eq!(choose(&[0.0, 2.0, 1.0], &nucleus, Some(&mut rng)), 1);
    }
}
