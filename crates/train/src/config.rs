//! The training config file (`configs/tiny.toml`): the dataset, the seed, and one table per
//! `train` subcommand. Every table has defaults; unknown keys are errors.

use std::path::PathBuf;

use data::config::{Invalid, Validate, require_counts};
use data::dataset::TaskKind;
use model::span_nav::{Freeze, SpanNavConfig};
use occ_vqvae::model::VqVaeConfig;
use occ_vqvae::pretrain::LossWeights;
use serde::{Deserialize, Serialize};

use crate::optim::OptimConfig;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainConfig {
    /// Dataset directory (format v2, or v1 without depth), relative to the working directory.
    pub dataset: PathBuf,
    /// Fixes model initialisation, data order and every random choice of a run.
    #[serde(default = "default_seed")]
    pub seed: u64,
    #[serde(default)]
    pub vqvae: VqVaeRun,
    /// SPAN-Nav's own architecture (shared by both stages).
    #[serde(default)]
    pub span_nav: SpanNavConfig,
    #[serde(default)]
    pub vlm: VlmSource,
    #[serde(default)]
    pub tokenizer: TokenizerConfig,
    #[serde(default = "StageRun::stage1")]
    pub stage1: StageRun,
    #[serde(default = "StageRun::stage2")]
    pub stage2: StageRun,
    /// `train vlm-pretrain`: the world pretraining that stands in for a pretrained VLM.
    #[serde(default)]
    pub vlm_pretrain: WorldPretrainRun,
}

/// `[vlm]`: where the vision-language model comes from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct VlmSource {
    /// The architecture as an HF `config.json` (relative to the working directory); its
    /// vocabulary size and special-token ids are replaced by the tokenizer's for a random
    /// initialisation.
    pub config: PathBuf,
    /// An HF Qwen3-VL directory (`config.json`, safetensors, `tokenizer.json`) to start from
    /// instead of random weights; `config` and `[tokenizer]` are then unused.
    pub weights: Option<PathBuf>,
}

impl Default for VlmSource {
    fn default() -> Self {
        Self { config: PathBuf::from("configs/vlm/tiny.json"), weights: None }
    }
}

/// `[tokenizer]`: the byte-level BPE trained on the dataset's text for a random VLM.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TokenizerConfig {
    /// Vocabulary size including the special tokens.
    pub vocab_size: usize,
    /// Merges need at least this many occurrences.
    pub min_frequency: u64,
}

impl Default for TokenizerConfig {
    fn default() -> Self {
        Self { vocab_size: 1024, min_frequency: 2 }
    }
}

/// Relative weights of the navigation tasks in a batch (0 leaves a task out).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TaskMix {
    pub pointgoal: f64,
    pub vln: f64,
    pub urban: f64,
}

impl Default for TaskMix {
    fn default() -> Self {
        Self { pointgoal: 1.0, vln: 1.0, urban: 1.0 }
    }
}

/// Weights of the loss terms. `L_occ` is BCE + Lovász hinge on the decoded occupancy.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct StageLossWeights {
    pub occ: f64,
    pub latent: f64,
    pub act: f64,
    pub qa: f64,
    /// The VQ loss of the discrete variant.
    pub vq: f64,
    /// With a multiple-trajectory head (`action_head.modes > 1`): `ε` in `[0, 1)`, the weight of
    /// the other modes' mean error beside the closest mode's in `L_act` (relaxed winner-takes-all;
    /// 0 trains only the closest mode).
    pub other_modes: f64,
    /// `L_stop`, with a stop output (`action_head.stop`).
    pub stop: f64,
}

impl Default for StageLossWeights {
    fn default() -> Self {
        Self { occ: 1.0, latent: 1.0, act: 1.0, qa: 1.0, vq: 1.0, other_modes: 0.0, stop: 1.0 }
    }
}

/// `[stage1]` / `[stage2]`: one training stage of SPAN-Nav.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct StageRun {
    /// Optimizer steps (each over `grad_accum` micro-batches).
    pub steps: u64,
    /// Navigation rows per micro-batch.
    pub batch_size: usize,
    /// QA rows per micro-batch (0: no QA co-training).
    pub qa_batch_size: usize,
    pub grad_accum: usize,
    pub log_every: u64,
    pub checkpoint_every: u64,
    pub keep_checkpoints: usize,
    /// Validation rows (navigation and QA each) evaluated at the end.
    pub val_rows: usize,
    pub mix: TaskMix,
    pub loss: StageLossWeights,
    /// The backbone's optimisation (vision encoder, LLM, VQ-VAE).
    pub optim: OptimConfig,
    /// Learning rate of the projectors, learned tokens, embeddings and the action head.
    pub head_lr: f64,
    pub freeze: Freeze,
    /// Tasks whose occupancy labels are never used (SPAN-Nav Generalize: `["vln"]`).
    pub no_occupancy_tasks: Vec<TaskKind>,
    /// Recompute memory-bound activations in the backward pass (burn's balanced gradient
    /// checkpointing): less memory for a full-size model, more compute.
    pub gradient_checkpointing: bool,
    /// Stage 1 only: initialise the occupancy encoder and decoder from `vqvae_from` (ED
    /// initialisation); `false` starts them random (the ablation).
    pub ed_init: bool,
    /// A `train vqvae` run directory (its `model.safetensors`).
    pub vqvae_from: PathBuf,
    /// Probability that a training navigation row is seen left–right mirrored (`span::mirror`;
    /// validation rows never are). Needs a camera rig that is its own mirror image.
    pub mirror: f64,
    /// Probability that a training row where the expert stops, of a goal-conditioned task, is
    /// seen with its prompt's goal redrawn uniformly within `action_head.stop_radius` of the
    /// robot (any bearing) and the label "stay" (not in the paper; `span::samples::Augment`).
    /// The expert stops within that radius of its goal, so its own stops never show a goal
    /// closer or behind; a policy that overshoots sees both. Needs `span_nav.goal_each_step`.
    pub stop_goal_redraw: f64,
}

impl StageRun {
    pub fn stage1() -> Self {
        Self {
            steps: 300,
            batch_size: 4,
            qa_batch_size: 2,
            grad_accum: 1,
            log_every: 10,
            checkpoint_every: 100,
            keep_checkpoints: 2,
            val_rows: 32,
            mix: TaskMix::default(),
            loss: StageLossWeights::default(),
            optim: OptimConfig::default(),
            head_lr: 1e-3,
            freeze: Freeze::default(),
            no_occupancy_tasks: Vec::new(),
            gradient_checkpointing: false,
            ed_init: true,
            vqvae_from: PathBuf::from("runs/vqvae"),
            mirror: 0.0,
            stop_goal_redraw: 0.0,
        }
    }

    pub fn stage2() -> Self {
        Self { ed_init: false, ..Self::stage1() }
    }
}

impl Default for StageRun {
    fn default() -> Self {
        Self::stage1()
    }
}

/// `[vlm_pretrain]`: world pretraining (`train vlm-pretrain`), the VLM trained on the
/// simulator's dense labels where no pretrained Qwen3-VL is at hand (`crate::world`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct WorldPretrainRun {
    pub steps: u64,
    /// Frame rows (per-patch depth and bird's-eye occupancy) per step.
    pub batch_size: usize,
    /// QA rows per step (0: none).
    pub qa_batch_size: usize,
    /// Instruction-grounding rows per step (0: none): a VLN instruction beside a walk, its own or
    /// another's, answered `yes` or `no`.
    pub grounding_batch_size: usize,
    /// Frames shown of a walk in a grounding row, evenly spaced from its start to its end.
    pub grounding_frames: usize,
    /// Occupancy voxels pooled per bird's-eye cell along x and along y.
    pub bev_pool: usize,
    pub log_every: u64,
    pub checkpoint_every: u64,
    pub keep_checkpoints: usize,
    /// Validation rows of each kind evaluated at the end.
    pub val_rows: usize,
    pub loss: WorldLossWeights,
    /// The VLM's optimisation.
    pub optim: OptimConfig,
    /// Learning rate of the dense heads (depth, bird's-eye, goal).
    pub head_lr: f64,
}

impl Default for WorldPretrainRun {
    fn default() -> Self {
        Self {
            steps: 300,
            batch_size: 8,
            qa_batch_size: 2,
            grounding_batch_size: 2,
            grounding_frames: 4,
            bev_pool: 10,
            log_every: 10,
            checkpoint_every: 100,
            keep_checkpoints: 2,
            val_rows: 32,
            loss: WorldLossWeights::default(),
            optim: OptimConfig::default(),
            head_lr: 1e-3,
        }
    }
}

/// Weights of world pretraining's loss terms.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct WorldLossWeights {
    /// Mean squared error of each patch's log-depth.
    pub depth: f64,
    /// Binary cross-entropy of the bird's-eye occupancy cells.
    pub bev: f64,
    pub qa: f64,
    pub grounding: f64,
    /// Mean squared error of the goal the prompt states, read from the row's last state
    /// (`world::targets::goal_features`); 0 leaves the goal head out.
    pub goal: f64,
}

impl Default for WorldLossWeights {
    fn default() -> Self {
        Self { depth: 1.0, bev: 1.0, qa: 1.0, grounding: 1.0, goal: 0.0 }
    }
}

impl Validate for WorldPretrainRun {
    fn validate(&self) -> Result<(), Invalid> {
        require_counts(&[
            ("steps", self.steps),
            ("batch_size", self.batch_size as u64),
            ("grounding_frames", self.grounding_frames as u64),
            ("bev_pool", self.bev_pool as u64),
            ("log_every", self.log_every),
            ("checkpoint_every", self.checkpoint_every),
            ("keep_checkpoints", self.keep_checkpoints as u64),
        ])?;
        let l = &self.loss;
        require_weights(&[
            ("loss.depth", l.depth),
            ("loss.bev", l.bev),
            ("loss.qa", l.qa),
            ("loss.grounding", l.grounding),
            ("loss.goal", l.goal),
        ])?;
        data::config::require_positive("head_lr", self.head_lr)?;
        self.optim.validate().map_err(|e| e.within("optim"))
    }
}

fn default_seed() -> u64 {
    42
}

/// `[vqvae]`: the VQ-VAE pretraining run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct VqVaeRun {
    pub batch_size: usize,
    /// Passes over the training split; the schedule spans them all.
    pub epochs: u64,
    /// When set, the run's length in steps instead of `epochs` passes (the schedule spans them;
    /// the last pass may be partial). For datasets larger than the pretraining needs.
    pub steps: Option<u64>,
    /// Steps between `metrics.jsonl` records (each the mean over its window).
    pub log_every: u64,
    pub checkpoint_every: u64,
    pub keep_checkpoints: usize,
    /// Steps between re-initialisations of codes no training latent chose since the last one;
    /// 0 never re-initialises.
    pub reinit_dead_every: u64,
    pub model: VqVaeConfig,
    pub loss: LossWeights,
    pub optim: OptimConfig,
}

impl Default for VqVaeRun {
    fn default() -> Self {
        Self {
            batch_size: 8,
            epochs: 20,
            steps: None,
            log_every: 10,
            checkpoint_every: 500,
            keep_checkpoints: 3,
            reinit_dead_every: 200,
            model: VqVaeConfig::default(),
            loss: LossWeights::default(),
            optim: OptimConfig::default(),
        }
    }
}

/// Fails with the first key whose weight is not a finite number ≥ 0.
fn require_weights(weights: &[(&str, f64)]) -> Result<(), Invalid> {
    match weights.iter().find(|&&(_, w)| !(w.is_finite() && w >= 0.0)) {
        Some(&(key, w)) => Err(Invalid::new(key, format!("expected a weight ≥ 0, got {w}"))),
        None => Ok(()),
    }
}

impl Validate for VqVaeRun {
    fn validate(&self) -> Result<(), Invalid> {
        require_counts(&[
            ("batch_size", self.batch_size as u64),
            ("epochs", self.epochs),
            ("steps", self.steps.unwrap_or(1)),
            ("log_every", self.log_every),
            ("checkpoint_every", self.checkpoint_every),
            ("keep_checkpoints", self.keep_checkpoints as u64),
        ])?;
        self.model.validate().map_err(|e| e.within("model"))?;
        self.loss.validate().map_err(|e| e.within("loss"))?;
        self.optim.validate().map_err(|e| e.within("optim"))
    }
}

impl Validate for StageRun {
    fn validate(&self) -> Result<(), Invalid> {
        require_counts(&[
            ("steps", self.steps),
            ("batch_size", self.batch_size as u64),
            ("grad_accum", self.grad_accum as u64),
            ("log_every", self.log_every),
            ("checkpoint_every", self.checkpoint_every),
            ("keep_checkpoints", self.keep_checkpoints as u64),
        ])?;
        let mix =
            [("mix.pointgoal", self.mix.pointgoal), ("mix.vln", self.mix.vln), ("mix.urban", self.mix.urban)];
        require_weights(&mix)?;
        if mix.iter().all(|&(_, w)| w == 0.0) {
            return Err(Invalid::new("mix", "at least one task needs a weight > 0"));
        }
        let l = &self.loss;
        require_weights(&[
            ("loss.occ", l.occ),
            ("loss.latent", l.latent),
            ("loss.act", l.act),
            ("loss.qa", l.qa),
            ("loss.vq", l.vq),
            ("loss.other_modes", l.other_modes),
            ("loss.stop", l.stop),
        ])?;
        if l.other_modes >= 1.0 {
            return Err(Invalid::new(
                "loss.other_modes",
                format!(
                    "expected a weight in [0, 1) (at 1 the other modes weigh as much as the closest), got {}",
                    l.other_modes
                ),
            ));
        }
        data::config::require_positive("head_lr", self.head_lr)?;
        for (key, p) in [("mirror", self.mirror), ("stop_goal_redraw", self.stop_goal_redraw)] {
            if !(0.0..=1.0).contains(&p) {
                return Err(Invalid::new(key, format!("expected a probability in [0, 1], got {p}")));
            }
        }
        self.optim.validate().map_err(|e| e.within("optim"))
    }
}

impl Validate for TrainConfig {
    fn validate(&self) -> Result<(), Invalid> {
        if self.dataset.as_os_str().is_empty() {
            return Err(Invalid::new("dataset", "expected a dataset directory"));
        }
        self.vqvae.validate().map_err(|e| e.within("vqvae"))?;
        self.span_nav.validate().map_err(|e| e.within("span_nav"))?;
        if self.tokenizer.vocab_size < 64 {
            return Err(Invalid::new(
                "tokenizer.vocab_size",
                format!("expected at least 64, got {}", self.tokenizer.vocab_size),
            ));
        }
        self.stage1.validate().map_err(|e| e.within("stage1"))?;
        self.stage2.validate().map_err(|e| e.within("stage2"))?;
        self.vlm_pretrain.validate().map_err(|e| e.within("vlm_pretrain"))?;
        for (stage, config) in [("stage1", &self.stage1), ("stage2", &self.stage2)] {
            let epsilon = config.loss.other_modes;
            if epsilon > 0.0 && self.span_nav.action_head.modes == 1 {
                return Err(Invalid::new(
                    format!("{stage}.loss.other_modes"),
                    format!(
                        "weighs the other modes of a multi-mode head, but span_nav.action_head.modes = 1; got {epsilon}"
                    ),
                ));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use std::path::Path;

    use data::config::parse_toml;

    use super::*;

    fn parse(text: &str) -> Result<TrainConfig, String> {
        parse_toml::<TrainConfig>(text, Path::new("t.toml")).map_err(|e| e.to_string())
    }

    #[test]
    fn defaults_fill_what_is_left_out() {
        let config = parse("dataset = \"data/tiny\"\n[vqvae]\nepochs = 2\n").unwrap();
        assert_eq!(config.seed, 42);
        assert_eq!(config.vqvae.epochs, 2);
        assert_eq!(config.vqvae.model, VqVaeConfig::default());
        // What the run writes as `config.toml` reads back the same.
        assert_eq!(parse(&toml::to_string(&config).unwrap()).unwrap(), config);
    }

    #[test]
    fn errors_name_the_file_and_the_key() {
        let err = parse("dataset = \"d\"\n[vqvae.model]\nchanels = 8\n").unwrap_err();
        assert!(err.contains("t.toml") && err.contains("chanels"), "{err}");
        let err = parse("dataset = \"d\"\n[vqvae.optim]\nlr = -1.0\n").unwrap_err();
        assert!(err.contains("vqvae.optim.lr"), "{err}");
        let err =
            parse("dataset = \"d\"\n[vqvae.model]\nchannels = 12\nchannel_mult = [1, 3]\n").unwrap_err();
        assert!(err.contains("vqvae.model.channels") && err.contains("36 channels"), "{err}");
        let err = parse("dataset = \"d\"\n[vqvae]\nbatch_size = 0\n").unwrap_err();
        assert!(err.contains("vqvae.batch_size"), "{err}");
        let err = parse("dataset = \"d\"\n[vqvae]\nsteps = 0\n").unwrap_err();
        assert!(err.contains("vqvae.steps"), "{err}");
        let err = parse("dataset = \"d\"\n[stage2.loss]\nother_modes = 0.1\n").unwrap_err();
        assert!(err.contains("stage2.loss.other_modes") && err.contains("modes = 1"), "{err}");
        let err =
            parse("dataset = \"d\"\n[span_nav.action_head]\nmodes = 3\n[stage1.loss]\nother_modes = 1.0\n")
                .unwrap_err();
        assert!(err.contains("stage1.loss.other_modes") && err.contains("[0, 1)"), "{err}");
    }
}
