//! `train vlm-pretrain`: the loop. Each step draws `batch_size` frame rows, `qa_batch_size` QA
//! rows and `grounding_batch_size` grounding rows (`rows`), and minimises
//! `w_depth·L_depth + w_bev·L_bev + w_goal·L_goal + w_qa·L_qa + w_grounding·L_grounding`: the mean
//! squared error of every patch's log-depth predicted from its visual token's last hidden state by
//! a linear head, the binary cross-entropy of the bird's-eye occupancy predicted from the row's
//! last state by another, the mean squared error of the prompt's goal read from the same state by
//! a third (when `w_goal > 0`), and the cross entropy of the QA and grounding answers through the
//! LM head. AdamW with warmup + cosine (`head_lr` for the dense heads), global-norm clipping,
//! checkpoints with an exact `--resume`, a stop on a non-finite loss.
//!
//! The run directory holds the contract (`config.toml`, `metrics.jsonl`, `checkpoints/`,
//! `report.json`, written last) and the pretrained VLM in HF layout: `config.json`,
//! `model.safetensors` (HF tensor names) and `tokenizer.json`, which `[vlm] weights` loads as it
//! loads a real Qwen3-VL directory. The heads are not part of it.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use burn::module::Module;
use burn::nn::{Linear, LinearConfig};
use burn::optim::{GradientsParams, ModuleOptimizer};
use burn::prelude::*;
use data::dataset::Dataset;
use model::backend::BackendKind;
use model::qwen3vl::Qwen3VlConfig;
use model::qwen3vl::save::save_weights;
use model::qwen3vl::tokenizer::Tokenizer;
use model::span_nav::{QaOutput, SpanNav, SpanNavConfig, image_processor};
use occ_vqvae::loss::bce_with_logits;
use serde::{Deserialize, Serialize};
use serde_json::json;

use super::rows::{FrameBatch, WorldRows, grounding_answer, grounding_question};
use super::targets::bev_len;
use crate::adamw::FusedAdamW;
use crate::clip::clip_global_norm;
use crate::config::{TrainConfig, WorldPretrainRun};
use crate::param_groups::split_off;
use crate::run_dir::{MODEL_FILE, OPTIMIZER_FILE, write_atomic};
use crate::setup::{open_dataset, setup};
use crate::span::batch::Inputs;
use crate::span::build::fit_to_tokenizer;
use crate::span::losses::qa_loss;
use crate::span::samples::{Corpus, batch_rng};
use crate::span::tokenizer::train_tokenizer;
use crate::span::trainer::TOKENIZER_FILE;
use crate::train_loop::{LoopPlan, Stepped, Trainee, resume_step, run_loop};

/// The pretrained VLM's files in the run directory (an HF Qwen3-VL directory).
pub const HF_CONFIG_FILE: &str = "config.json";
pub use model::qwen3vl::load::WEIGHTS_FILE as HF_WEIGHTS_FILE;

/// What `train vlm-pretrain` was asked to do.
#[derive(Debug, Clone)]
pub struct WorldArgs {
    pub config: Option<PathBuf>,
    pub out: PathBuf,
    pub backend: BackendKind,
    pub max_steps: Option<u64>,
    pub resume: bool,
}

/// The VLM (inside a SpanNav without its spatial side, whose layout and QA path it uses) and the
/// dense heads of world pretraining.
#[derive(Module, Debug)]
pub struct WorldModel {
    pub nav: SpanNav,
    /// `[hidden] → [merge²]`: each patch's log-depth from its visual token's last state.
    pub depth: Linear,
    /// `[hidden] → [cells]`: the bird's-eye occupancy logits from the row's last state.
    pub bev: Linear,
    /// `[hidden] → [3]`: the prompt's goal (`targets::goal_features`) from the row's last state;
    /// present when `[vlm_pretrain.loss] goal` is above zero.
    pub goal: Option<Linear>,
}

/// The frame rows' loss terms, with the predictions validation scores.
pub struct FrameLosses {
    pub depth: Tensor<1>,
    /// `L_bev` and the logits `[A, cells]` of the labelled rows.
    pub bev: Option<(Tensor<1>, Tensor<2>)>,
    /// `L_goal` over the rows that state a goal.
    pub goal: Option<Tensor<1>>,
}

impl WorldModel {
    /// With a goal head when `goal`.
    pub fn new(
        span_nav: &SpanNavConfig,
        vlm: &Qwen3VlConfig,
        bev_cells: usize,
        goal: bool,
        device: &Device,
    ) -> Self {
        let config = SpanNavConfig { occupancy: false, cot: false, ..span_nav.clone() };
        let nav = SpanNav::new(&config, vlm, &Default::default(), device);
        let hidden = vlm.text.hidden_size;
        let merge = vlm.vision.spatial_merge_size;
        Self {
            nav,
            depth: LinearConfig::new(hidden, merge * merge).init(device),
            bev: LinearConfig::new(hidden, bev_cells).init(device),
            goal: goal.then(|| LinearConfig::new(hidden, 3).init(device)),
        }
    }

    /// `L_depth`; `L_bev` over the rows with an occupancy label; with a goal head, `L_goal`, the
    /// mean squared error of the goal features over the rows that state a goal.
    pub fn frame_losses(&self, batch: &FrameBatch) -> Result<FrameLosses> {
        let states = self.nav.frame_rows(&batch.rows)?;
        let [b, s, hidden] = states.hidden.dims();
        let flat = states.hidden.reshape([b * s, hidden]);
        let device = flat.device();
        let select = |rows: Vec<i64>| {
            let n = rows.len();
            flat.clone().select(0, Tensor::<1, Int>::from_data(TensorData::new(rows, [n]), &device))
        };
        let visual: Vec<i64> = states
            .visual_columns
            .iter()
            .enumerate()
            .flat_map(|(r, frames)| frames.iter().flatten().map(move |&c| (r * s + c) as i64))
            .collect();
        let depth = (self.depth.forward(select(visual)) - batch.depth.clone()).powi_scalar(2).mean();
        let last = |rows: &[usize]| select(rows.iter().map(|&r| (r * s + s - 1) as i64).collect());
        let bev = batch.bev.as_ref().map(|(targets, rows)| {
            let logits = self.bev.forward(last(rows));
            (bce_with_logits(logits.clone(), targets.clone()), logits)
        });
        let goal = match (&self.goal, &batch.goal) {
            (Some(head), Some((targets, rows))) => {
                Some((head.forward(last(rows)) - targets.clone()).powi_scalar(2).mean())
            }
            _ => None,
        };
        Ok(FrameLosses { depth, bev, goal })
    }
}

/// `report.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WorldReport {
    pub backend: BackendKind,
    pub steps: u64,
    pub total_steps: u64,
    pub train_seconds: f64,
    /// Frame, QA and grounding rows per second of training.
    pub samples_per_second: f64,
    /// Each loss term's mean over the run's first logging window (the same when resumed) and this
    /// invocation's last.
    pub first_losses: BTreeMap<String, f64>,
    pub last_losses: BTreeMap<String, f64>,
    /// On the validation split: `L_depth`, and that of the best constant (each patch position's
    /// mean log-depth over the same rows), which a model that ignores its frames cannot beat.
    pub val_depth: f64,
    pub val_depth_constant: f64,
    /// `L_bev`, its best constant (each cell's occupied fraction over the same rows) and the
    /// occupied cells' IoU (logit > 0), where the rows have occupancy labels.
    pub val_bev: Option<f64>,
    pub val_bev_constant: Option<f64>,
    pub val_bev_iou: Option<f64>,
    pub val_qa: Option<f64>,
    /// `L_grounding` and the share of rows whose answer is predicted exactly (every token the
    /// argmax), where the split has two VLN episodes or more.
    pub val_grounding: Option<f64>,
    pub val_grounding_accuracy: Option<f64>,
    /// With a goal head: `L_goal` and that of the features' mean over the same rows, which a
    /// model that does not read the prompt's goal cannot beat.
    #[serde(default)]
    pub val_goal: Option<f64>,
    #[serde(default)]
    pub val_goal_constant: Option<f64>,
}

/// What a run trains and validates on.
struct WorldData {
    dataset: Dataset,
    train: Corpus,
    val: Corpus,
    train_rows: WorldRows,
    val_rows: WorldRows,
}

/// Checks the run's input before its directory exists; the data it loads on the way.
fn check(config: &TrainConfig, config_path: &Path) -> Result<WorldData> {
    let dataset = open_dataset(config, config_path)?;
    let train = Corpus::load(&dataset, "train", false, &[])?;
    let val = Corpus::load(&dataset, "val", false, &[])?;
    let train_rows = WorldRows::new(&dataset, &train)?;
    let val_rows = WorldRows::new(&dataset, &val)?;
    Qwen3VlConfig::load(&config.vlm.config)
        .with_context(|| format!("{}: key `vlm.config`", config_path.display()))?;
    Ok(WorldData { dataset, train, val, train_rows, val_rows })
}

/// One world-pretraining step: frame, QA and grounding rows drawn from the step's own stream,
/// the weighted loss, clipping and AdamW (`head_lr` for the dense heads).
struct WorldStep<'a> {
    /// Taken by each update and put back (burn's optimizer consumes the module).
    model: Option<WorldModel>,
    optimizer: ModuleOptimizer,
    inputs: Inputs<'a>,
    rows: &'a WorldRows,
    corpus: &'a Corpus,
    run: &'a WorldPretrainRun,
    seed: u64,
    device: Device,
}

impl Trainee for WorldStep<'_> {
    fn step(&mut self, step: u64, lr: f64) -> Result<Stepped> {
        let (wc, inputs, device) = (self.run, &self.inputs, &self.device);
        let model = self.model.take().expect("the model is in place between steps");
        let mut rng = batch_rng(self.seed, step, 0);
        let frame_rows = self.rows.draw_frames(wc.batch_size, &mut rng);
        let qa_rows = self.corpus.draw_qa(wc.qa_batch_size, &mut rng);
        let pairs = self.rows.draw_grounding(wc.grounding_batch_size, &mut rng);
        let batch = inputs.frames(&model.nav, &frame_rows, wc.bev_pool, device)?;
        let FrameLosses { depth, bev, goal } = model.frame_losses(&batch)?;
        let l = &wc.loss;
        let mut terms = vec![("depth", depth.clone())];
        let mut total_loss = depth.mul_scalar(l.depth);
        if let Some((bev, _)) = bev {
            total_loss = total_loss + bev.clone().mul_scalar(l.bev);
            terms.push(("bev", bev));
        }
        if let Some(goal) = goal {
            total_loss = total_loss + goal.clone().mul_scalar(l.goal);
            terms.push(("goal", goal));
        }
        if !qa_rows.is_empty() {
            let qa = qa_loss(&model.nav.qa_forward(&inputs.qa(&model.nav, &qa_rows, device)?)?);
            total_loss = total_loss + qa.clone().mul_scalar(l.qa);
            terms.push(("qa", qa));
        }
        if !pairs.is_empty() {
            let out = model.nav.qa_forward(&inputs.grounding(
                &model.nav,
                &pairs,
                wc.grounding_frames,
                device,
            )?)?;
            let grounding = qa_loss(&out);
            total_loss = total_loss + grounding.clone().mul_scalar(l.grounding);
            terms.push(("grounding", grounding));
        }
        let mut host: Vec<(&'static str, f64)> =
            vec![("loss", f64::from(total_loss.clone().into_scalar::<f32>()))];
        host.extend(terms.iter().map(|(n, t)| (*n, f64::from(t.clone().into_scalar::<f32>()))));
        if let Some(&(term, value)) = host.iter().find(|(_, v)| !v.is_finite()) {
            return Ok(Stepped::NonFinite { term, value });
        }
        let mut grads = GradientsParams::from_grads(total_loss.backward(), &model);
        let grad_norm = clip_global_norm(&model, &mut grads, wc.optim.grad_clip);
        let (backbone, heads) = split_off(&[&model.depth, &model.bev, &model.goal], grads);
        let model = self.optimizer.step(lr, model, backbone);
        self.model = Some(self.optimizer.step(lr * (wc.head_lr / wc.optim.lr), model, heads));
        let rows = (frame_rows.len() + qa_rows.len() + pairs.len()) as u64;
        Ok(Stepped::Done { terms: vec![host], rows, grad_norm })
    }

    fn save(&self, dir: &Path) -> Result<()> {
        let model = self.model.as_ref().expect("the model is in place between steps");
        model.clone().save_file(dir.join(MODEL_FILE))?;
        self.optimizer.save(dir.join(OPTIMIZER_FILE))?;
        Ok(())
    }
}

/// Runs world pretraining; returns what it wrote to `report.json`.
pub fn run(args: &WorldArgs) -> Result<WorldReport> {
    let mut loaded = None;
    let setup = setup(
        args.config.as_deref(),
        &args.out,
        args.resume,
        |c| c.vlm_pretrain.keep_checkpoints,
        |config, path| {
            loaded = Some(check(config, path)?);
            Ok(())
        },
    )?;
    let WorldData { dataset, train: corpus, val, train_rows: rows, val_rows } =
        loaded.expect("loaded by the check");
    let config = setup.config.clone();
    let wc: WorldPretrainRun = config.vlm_pretrain.clone();
    let root = setup.run.root().to_owned();

    // The tokenizer and the VLM's config: made once, when the run starts.
    let tokenizer_path = root.join(TOKENIZER_FILE);
    let vlm_path = root.join(HF_CONFIG_FILE);
    if setup.resume_from.is_none() {
        let mut texts = corpus.texts();
        texts.extend([grounding_question(""), grounding_answer(true).into(), grounding_answer(false).into()]);
        train_tokenizer(&texts, &config.tokenizer, &tokenizer_path)?;
        let tokenizer = Tokenizer::from_file(&tokenizer_path)?;
        let vlm = fit_to_tokenizer(Qwen3VlConfig::load(&config.vlm.config)?, &tokenizer, &tokenizer_path)?;
        write_atomic(&vlm_path, serde_json::to_string_pretty(&vlm.to_json())?.as_bytes())?;
    }
    let tokenizer = Tokenizer::from_file(&tokenizer_path)?;
    let vlm = Qwen3VlConfig::load(&vlm_path)?;
    let processor = image_processor(&vlm);
    let cells = bev_len(dataset.manifest().grid.shape_zxy(), wc.bev_pool);

    let inference = args.backend.device()?;
    let device = inference.clone().autodiff();
    device.seed(config.seed);
    let mut model = WorldModel::new(&config.span_nav, &vlm, cells, wc.loss.goal > 0.0, &device).materialize();
    let mut optimizer: ModuleOptimizer = FusedAdamW::init(wc.optim.weight_decay as f32);
    let start = resume_step(setup.resume_from.as_deref(), config.seed)?;
    if let Some(checkpoint) = &setup.resume_from {
        let path = checkpoint.join(MODEL_FILE);
        model = model
            .try_load_file(&path)
            .with_context(|| format!("{}: cannot load the model", path.display()))?;
        let path = checkpoint.join(OPTIMIZER_FILE);
        optimizer = optimizer
            .load(&path)
            .with_context(|| format!("{}: cannot load the optimizer", path.display()))?;
    }
    let no_occupancy = [];
    let inputs = Inputs {
        dataset: &dataset,
        corpus: &corpus,
        tokenizer: &tokenizer,
        processor: &processor,
        no_occupancy: &no_occupancy,
    };
    let val_inputs = Inputs { corpus: &val, ..inputs };

    let total = wc.steps;
    let end = args.max_steps.map_or(total, |m| m.min(total));
    let schedule = wc.optim.schedule(total);
    let plan = LoopPlan {
        name: "vlm-pretrain",
        start,
        end,
        schedule: &schedule,
        log_every: wc.log_every,
        checkpoint_every: wc.checkpoint_every,
        keep_checkpoints: wc.keep_checkpoints,
        seed: config.seed,
        non_finite_advice: "Lower `vlm_pretrain.optim.lr` / `vlm_pretrain.head_lr` or raise \
                            `vlm_pretrain.optim.grad_clip`"
            .into(),
    };
    let mut trainee = WorldStep {
        model: Some(model),
        optimizer,
        inputs,
        rows: &rows,
        corpus: &corpus,
        run: &wc,
        seed: config.seed,
        device,
    };
    let (summary, mut metrics) = run_loop(&setup.run, setup.resume_from.as_deref(), &plan, &mut trainee)?;
    let model = trainee.model.take().expect("the loop leaves the model in place");
    let trained = model.valid();
    data::durable::write_with(&root.join(HF_WEIGHTS_FILE), |tmp| {
        save_weights(&trained.nav.vlm, tmp).map_err(|e| std::io::Error::other(e.to_string()))
    })
    .context("writing the pretrained VLM")?;
    let v = validate(&trained, &val_inputs, &val_rows, &wc, config.seed, &inference)?;
    let report = WorldReport {
        backend: args.backend,
        steps: end.max(start),
        total_steps: total,
        train_seconds: summary.seconds,
        samples_per_second: summary.samples_per_second(),
        first_losses: summary.first.unwrap_or_default(),
        last_losses: summary.last,
        val_depth: v.val_depth,
        val_depth_constant: v.val_depth_constant,
        val_bev: v.val_bev,
        val_bev_constant: v.val_bev_constant,
        val_bev_iou: v.val_bev_iou,
        val_qa: v.val_qa,
        val_grounding: v.val_grounding,
        val_grounding_accuracy: v.val_grounding_accuracy,
        val_goal: v.val_goal,
        val_goal_constant: v.val_goal_constant,
    };
    let mut record = serde_json::to_value(&report)?;
    record["kind"] = json!("val");
    record["step"] = json!(report.steps);
    metrics.append(&record)?;
    setup.run.finish(&report, &["loss", "depth", "bev", "qa", "grounding", "goal"])?;
    Ok(report)
}

/// The mean squared error of the per-position mean of `rows` (equal lengths) against them.
fn constant_mse(rows: &[Vec<f32>]) -> f64 {
    let n = rows.len() as f64;
    let len = rows.first().map_or(0, Vec::len);
    let mut error = 0.0;
    for i in 0..len {
        let mean = rows.iter().map(|r| f64::from(r[i])).sum::<f64>() / n;
        error += rows.iter().map(|r| (f64::from(r[i]) - mean).powi(2)).sum::<f64>();
    }
    error / (n * len.max(1) as f64)
}

/// The binary cross-entropy of each cell's occupied fraction over `rows` (0/1) against them.
fn constant_bce(rows: &[Vec<f32>]) -> f64 {
    let n = rows.len() as f64;
    let len = rows.first().map_or(0, Vec::len);
    let mut loss = 0.0;
    for i in 0..len {
        let p = rows.iter().map(|r| f64::from(r[i])).sum::<f64>() / n;
        if p > 0.0 && p < 1.0 {
            loss -= n * (p * p.ln() + (1.0 - p) * (1.0 - p).ln());
        }
    }
    loss / (n * len.max(1) as f64)
}

/// Whether each row's answer tokens are all the argmax of their logits.
fn exact_answers(out: &QaOutput, lengths: &[usize]) -> Result<Vec<bool>> {
    let argmax: Vec<i64> = out
        .logits
        .clone()
        .argmax(1)
        .into_data()
        .convert::<i64>()
        .try_into_vec::<i64>()
        .map_err(|e| anyhow::anyhow!("answer argmax: {e:?}"))?;
    let mut k = 0;
    Ok(lengths
        .iter()
        .map(|&n| {
            let right = (k..k + n).all(|i| argmax[i] == i64::from(out.targets[i]));
            k += n;
            right
        })
        .collect())
}

fn host_vec(t: Tensor<2>) -> Result<Vec<f32>> {
    t.into_data().convert::<f32>().try_into_vec::<f32>().map_err(|e| anyhow::anyhow!("{e:?}"))
}

/// The validation figures of [`WorldReport`].
struct Validation {
    val_depth: f64,
    val_depth_constant: f64,
    val_bev: Option<f64>,
    val_bev_constant: Option<f64>,
    val_bev_iou: Option<f64>,
    val_qa: Option<f64>,
    val_grounding: Option<f64>,
    val_grounding_accuracy: Option<f64>,
    val_goal: Option<f64>,
    val_goal_constant: Option<f64>,
}

/// Validation on `val_rows` rows of each kind, drawn from a stream of its own (the same at the
/// end of every run of a config).
fn validate(
    model: &WorldModel,
    inputs: &Inputs,
    rows: &WorldRows,
    wc: &WorldPretrainRun,
    seed: u64,
    device: &Device,
) -> Result<Validation> {
    let mut rng = batch_rng(seed, u64::MAX, 0);
    let host = |t: Tensor<1>| f64::from(t.into_scalar::<f32>());
    let (mut depth, mut bev, mut batches, mut bev_batches) = (0.0, 0.0, 0usize, 0usize);
    let (mut depth_targets, mut bev_targets) = (Vec::new(), Vec::new());
    let (mut goal, mut goal_batches, mut goal_targets) = (0.0, 0usize, Vec::new());
    let (mut intersection, mut union) = (0u64, 0u64);
    let mut done = 0;
    while done < wc.val_rows {
        let n = wc.batch_size.min(wc.val_rows - done);
        let drawn = rows.draw_frames(n, &mut rng);
        let batch = inputs.frames(&model.nav, &drawn, wc.bev_pool, device)?;
        let FrameLosses { depth: d, bev: b, goal: g } = model.frame_losses(&batch)?;
        depth += host(d);
        if let (Some(loss), Some((targets, _))) = (g, &batch.goal) {
            goal += host(loss);
            goal_batches += 1;
            goal_targets.extend(host_vec(targets.clone())?.chunks_exact(3).map(<[f32]>::to_vec));
        }
        let values = host_vec(batch.depth.clone())?;
        let per_row = values.len() / n;
        depth_targets.extend(values.chunks_exact(per_row).map(<[f32]>::to_vec));
        if let (Some((loss, logits)), Some((targets, _))) = (b, &batch.bev) {
            bev += host(loss);
            bev_batches += 1;
            let cells = targets.dims()[1];
            let (logits, targets) = (host_vec(logits)?, host_vec(targets.clone())?);
            for (p, t) in logits.iter().zip(&targets) {
                let (p, t) = (*p > 0.0, *t > 0.5);
                intersection += u64::from(p && t);
                union += u64::from(p || t);
            }
            bev_targets.extend(targets.chunks_exact(cells).map(<[f32]>::to_vec));
        }
        batches += 1;
        done += n;
    }
    let qa = if wc.qa_batch_size > 0 && !inputs.corpus.qa.is_empty() {
        let drawn = inputs.corpus.draw_qa(wc.val_rows.min(inputs.corpus.qa.len()).max(1), &mut rng);
        let chunks: Vec<&[usize]> = drawn.chunks(wc.qa_batch_size).collect();
        let mut total = 0.0;
        for chunk in &chunks {
            total += host(qa_loss(&model.nav.qa_forward(&inputs.qa(&model.nav, chunk, device)?)?));
        }
        Some(total / chunks.len() as f64)
    } else {
        None
    };
    let pairs = rows.draw_grounding(wc.val_rows, &mut rng);
    let grounding = if wc.grounding_batch_size > 0 && !pairs.is_empty() {
        let (mut total, mut right, mut chunks) = (0.0, 0usize, 0usize);
        for chunk in pairs.chunks(wc.grounding_batch_size) {
            let qa = inputs.grounding(&model.nav, chunk, wc.grounding_frames, device)?;
            let lengths: Vec<usize> = qa.iter().map(|q| q.answer.len()).collect();
            let out = model.nav.qa_forward(&qa)?;
            total += host(qa_loss(&out));
            right += exact_answers(&out, &lengths)?.into_iter().filter(|&r| r).count();
            chunks += 1;
        }
        Some((total / chunks as f64, right as f64 / pairs.len() as f64))
    } else {
        None
    };
    let labelled = bev_batches > 0;
    Ok(Validation {
        val_depth: depth / batches.max(1) as f64,
        val_depth_constant: constant_mse(&depth_targets),
        val_bev: labelled.then(|| bev / bev_batches as f64),
        val_bev_constant: labelled.then(|| constant_bce(&bev_targets)),
        val_bev_iou: labelled.then(|| if union == 0 { 1.0 } else { intersection as f64 / union as f64 }),
        val_qa: qa,
        val_grounding: grounding.map(|g| g.0),
        val_grounding_accuracy: grounding.map(|g| g.1),
        val_goal: (goal_batches > 0).then(|| goal / goal_batches as f64),
        val_goal_constant: (goal_batches > 0).then(|| constant_mse(&goal_targets)),
    })
}
