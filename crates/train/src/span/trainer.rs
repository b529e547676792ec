//! `train stage1` (teacher forcing) and `train stage2` (student forcing): the co-training loop
//! over navigation and QA micro-batches, gradient accumulation, global-norm clipping, AdamW with
//! two learning rates (backbone; projectors, learned tokens and heads), warmup + cosine,
//! checkpoints with an exact `--resume`, a stop on a non-finite loss before anything is written.
//!
//! A stage's run directory holds, besides the contract (`config.toml`, `metrics.jsonl`,
//! `checkpoints/`, `report.json`): `tokenizer.json`, `vlm.json` (the VLM's HF `config.json` as
//! used) and `model.bpk`, the final weights the next stage or `train export` starts from.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use burn::module::Module;
use burn::optim::ModuleOptimizer;
use burn::prelude::*;
use burn::store::{ModuleSnapshot, SafetensorsStore};
use data::dataset::Dataset;
use model::backend::BackendKind;
use model::qwen3vl::Qwen3VlConfig;
use model::qwen3vl::load::{Checkpoint, load_weights};
use model::qwen3vl::tokenizer::Tokenizer;
use model::span_nav::{Forcing, SpanNav, applied_fully};
use occ_vqvae::pretrain::IouCounts;
use serde::{Deserialize, Serialize};
use serde_json::json;

use super::batch::Inputs;
use super::losses::{StageKind, latent_loss, occupancy_loss, qa_loss, stop_labels, stop_loss};
use super::prefetch::ahead;
use super::samples::{Corpus, batch_rng};
use super::step::{StageStep, StepParts, Stepped};
use super::tokenizer::train_tokenizer;
use crate::adamw::FusedAdamW;
use crate::checkpoint::TrainState;
use crate::config::{StageRun, TrainConfig};
use crate::progress::step_bar;
use crate::run_dir::MODEL_FILE;
use crate::run_dir::{OPTIMIZER_FILE, write_atomic};
use crate::setup::{Setup, check_grid, open_dataset, setup};
use crate::window::{Summary, Window, save_checkpoint};

pub const TOKENIZER_FILE: &str = "tokenizer.json";
pub const VLM_CONFIG_FILE: &str = "vlm.json";
/// Steps read ahead of the trainer on the prefetch thread.
const PREFETCH_STEPS: usize = 2;

/// What `train stage1` / `train stage2` was asked to do.
#[derive(Debug, Clone)]
pub struct StageArgs {
    pub stage: StageKind,
    /// Required for a new run; with `resume` it must equal the run's `config.toml` if given.
    pub config: Option<PathBuf>,
    /// Stage 2: the stage-1 run directory to start from.
    pub from: Option<PathBuf>,
    pub out: PathBuf,
    pub backend: BackendKind,
    pub max_steps: Option<u64>,
    pub resume: bool,
}

/// `report.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StageReport {
    pub stage: u8,
    pub backend: BackendKind,
    pub steps: u64,
    pub total_steps: u64,
    pub train_seconds: f64,
    /// Navigation plus QA rows per second of training.
    pub samples_per_second: f64,
    /// Where this invocation's training seconds went (absent in runs from before it was kept).
    #[serde(default)]
    pub seconds_by_part: StepParts,
    /// Each loss term's mean over the run's first logging window (the same when resumed) and this
    /// invocation's last.
    pub first_losses: BTreeMap<String, f64>,
    pub last_losses: BTreeMap<String, f64>,
    /// On validation rows, planning as at inference (student forcing): `L_act`, occupancy
    /// `L_occ`, IoU and `L_latent` of the annotated rows (absent without occupancy or annotated
    /// rows), `L_qa`.
    pub val_act: f64,
    /// `L_act` with the action reading `Enc(O_GT)` (teacher forcing) on the batches whose rows
    /// all have occupancy: what perfect perception would give (absent without CoT).
    pub val_act_teacher: Option<f64>,
    pub val_occ: Option<f64>,
    pub val_iou: Option<f64>,
    pub val_latent: Option<f64>,
    /// The `L_latent` of the per-cell mean of the same rows' targets, the best prediction that
    /// ignores its inputs: `val_latent` near it means the occupancy path does not read the frames.
    pub val_latent_constant: Option<f64>,
    pub val_qa: Option<f64>,
    /// `L_stop` (with a stop output), planning as at inference.
    #[serde(default)]
    pub val_stop: Option<f64>,
}

impl StageKind {
    pub(super) fn number(self) -> u8 {
        match self {
            StageKind::One => 1,
            StageKind::Two => 2,
        }
    }

    pub(super) fn run_config(self, config: &TrainConfig) -> &StageRun {
        match self {
            StageKind::One => &config.stage1,
            StageKind::Two => &config.stage2,
        }
    }

    pub(super) fn forcing(self) -> Forcing {
        match self {
            StageKind::One => Forcing::Teacher,
            StageKind::Two => Forcing::Student,
        }
    }
}

/// The random VLM's config with the tokenizer's vocabulary and special-token ids.
pub fn fit_to_tokenizer(mut vlm: Qwen3VlConfig, tokenizer: &Tokenizer, path: &Path) -> Result<Qwen3VlConfig> {
    let id = |name: &str| {
        tokenizer
            .token_id(name)
            .with_context(|| format!("{}: the tokenizer has no `{name}` token", path.display()))
    };
    vlm.text.vocab_size = tokenizer.vocab_size();
    vlm.image_token_id = id("<|image_pad|>")?;
    vlm.video_token_id = id("<|video_pad|>")?;
    vlm.vision_start_token_id = id("<|vision_start|>")?;
    vlm.vision_end_token_id = id("<|vision_end|>")?;
    Ok(vlm)
}

/// The file of a stage-2 run that records its `--from`, so that a run stopped before its first
/// checkpoint can start again from the same stage-1 run with `--resume` alone.
const FROM_FILE: &str = "from.json";

/// Stage 2's stage-1 run: `--from`, or for `--resume` the one the run recorded; checked to be a
/// finished stage-1 run unless the stage resumes from a checkpoint (which holds the weights).
fn stage1_run(args: &StageArgs) -> Result<Option<PathBuf>> {
    if args.stage == StageKind::One {
        return Ok(None);
    }
    let recorded = args.out.join(FROM_FILE);
    let from = match &args.from {
        Some(from) => from.clone(),
        None if args.resume && recorded.is_file() => {
            let text = std::fs::read_to_string(&recorded)
                .with_context(|| format!("{}: cannot read", recorded.display()))?;
            let value: serde_json::Value =
                serde_json::from_str(&text).with_context(|| format!("{}: not JSON", recorded.display()))?;
            let path = value["stage1"]
                .as_str()
                .with_context(|| format!("{}: no `stage1` path", recorded.display()))?;
            PathBuf::from(path)
        }
        None if args.resume => return Ok(None),
        None => bail!("stage 2 needs --from, a stage-1 run directory"),
    };
    if !args.resume {
        check_finished_stage1(&from)?;
    }
    Ok(Some(from))
}

fn check_finished_stage1(from: &Path) -> Result<()> {
    // `report.json` is written last: without it the run did not finish.
    for file in [MODEL_FILE, TOKENIZER_FILE, VLM_CONFIG_FILE, crate::run_dir::REPORT_FILE] {
        if !from.join(file).is_file() {
            bail!("{}: no {file}; is it a finished `train stage1` run?", from.display());
        }
    }
    Ok(())
}

/// Stage 2's stage-1 run once the run directory is open: needed (and checked) when the stage
/// starts from step 0, new or resumed, and then recorded in the run directory.
fn starting_point(stage: StageKind, setup: &Setup, from: Option<PathBuf>) -> Result<Option<PathBuf>> {
    if stage == StageKind::One || setup.resume_from.is_some() {
        return Ok(from);
    }
    let root = setup.run.root();
    let from = from.with_context(|| {
        format!(
            "{}: the run stopped before its first checkpoint and records no stage-1 run; pass --from",
            root.display()
        )
    })?;
    check_finished_stage1(&from)?;
    // Absolute, so that a resume from another working directory finds the same run.
    let from = std::fs::canonicalize(&from).with_context(|| format!("{}: cannot resolve", from.display()))?;
    let record = serde_json::json!({ "stage1": from.to_string_lossy() });
    write_atomic(&root.join(FROM_FILE), serde_json::to_string_pretty(&record)?.as_bytes())
        .context("recording the stage-1 run")?;
    Ok(Some(from))
}

/// The dataset and the stage's training and validation rows.
struct StageData {
    dataset: Dataset,
    train: Corpus,
    val: Corpus,
}

/// Everything a stage checks on user input before its run directory exists; the data it loads
/// on the way.
fn check_stage(
    config: &TrainConfig,
    config_path: &Path,
    args: &StageArgs,
    from: Option<&Path>,
) -> Result<StageData> {
    let dataset = open_dataset(config, config_path)?;
    check_grid(config, config_path, &dataset)?;
    let waypoints = dataset.manifest().trajectory_waypoints;
    if waypoints != config.span_nav.waypoints {
        bail!(
            "{}: key `span_nav.waypoints` = {}, but dataset {} has {waypoints} waypoints per trajectory",
            config_path.display(),
            config.span_nav.waypoints,
            dataset.root().display()
        );
    }
    let sc = args.stage.run_config(config);
    if sc.mirror > 0.0 {
        let manifest = dataset.manifest();
        if let Some(why) = super::mirror::check_mirrorable(&manifest.cameras, &manifest.grid) {
            bail!(
                "{}: key `stage{}.mirror` = {}, but dataset {} cannot be mirrored: {why}",
                config_path.display(),
                args.stage.number(),
                sc.mirror,
                dataset.root().display()
            );
        }
    }
    let train = Corpus::load(&dataset, "train", args.stage == StageKind::One, &sc.no_occupancy_tasks)?;
    let val = Corpus::load(&dataset, "val", false, &sc.no_occupancy_tasks)?;
    if !args.resume {
        if args.stage == StageKind::One && config.stage1.ed_init && config.span_nav.occupancy {
            let weights = config.stage1.vqvae_from.join(crate::run_dir::VQVAE_WEIGHTS_FILE);
            if !weights.is_file() {
                bail!(
                    "{}: key `stage1.vqvae_from`: {} does not exist; run `train vqvae` first or set \
                     `stage1.ed_init = false`",
                    config_path.display(),
                    weights.display()
                );
            }
        }
        if config.vlm.weights.is_none() && from.is_none() {
            Qwen3VlConfig::load(&config.vlm.config)
                .with_context(|| format!("{}: key `vlm.config`", config_path.display()))?;
        }
    }
    Ok(StageData { dataset, train, val })
}

/// Builds the model, tokenizer and VLM config of a new or resumed run (weights loaded).
fn build(
    setup: &Setup,
    from: Option<&Path>,
    stage: StageKind,
    corpus: &Corpus,
    device: &Device,
) -> Result<(SpanNav, Tokenizer, Qwen3VlConfig)> {
    let config = &setup.config;
    let root = setup.run.root();
    let tokenizer_path = root.join(TOKENIZER_FILE);
    let vlm_path = root.join(VLM_CONFIG_FILE);
    let mut hf_weights = None;
    if setup.resume_from.is_none() {
        if let Some(from) = from {
            std::fs::copy(from.join(TOKENIZER_FILE), &tokenizer_path).context("copying the tokenizer")?;
            std::fs::copy(from.join(VLM_CONFIG_FILE), &vlm_path).context("copying the VLM config")?;
        } else if let Some(dir) = &config.vlm.weights {
            std::fs::copy(dir.join(TOKENIZER_FILE), &tokenizer_path)
                .with_context(|| format!("{}: cannot copy tokenizer.json", dir.display()))?;
            std::fs::copy(dir.join("config.json"), &vlm_path)
                .with_context(|| format!("{}: cannot copy config.json", dir.display()))?;
            hf_weights = Some(dir.clone());
        } else {
            train_tokenizer(&corpus.texts(), &config.tokenizer, &tokenizer_path)?;
            let tokenizer = Tokenizer::from_file(&tokenizer_path)?;
            let vlm =
                fit_to_tokenizer(Qwen3VlConfig::load(&config.vlm.config)?, &tokenizer, &tokenizer_path)?;
            write_atomic(&vlm_path, serde_json::to_string_pretty(&vlm.to_json())?.as_bytes())?;
        }
    }
    let tokenizer = Tokenizer::from_file(&tokenizer_path)?;
    let vlm = Qwen3VlConfig::load(&vlm_path)?;
    device.seed(config.seed);
    let mut model = SpanNav::new(&config.span_nav, &vlm, &config.vqvae.model, device).materialize();
    let load = |model: SpanNav, path: &Path| -> Result<SpanNav> {
        model.try_load_file(path).with_context(|| format!("{}: cannot load the model", path.display()))
    };
    if let Some(checkpoint) = &setup.resume_from {
        model = load(model, &checkpoint.join(MODEL_FILE))?;
    } else if let Some(from) = from {
        model = load(model, &from.join(MODEL_FILE))?;
    } else {
        if let Some(dir) = hf_weights {
            let checkpoint = Checkpoint::open(&dir)?;
            model.vlm = load_weights(model.vlm, &checkpoint)?;
        }
        if stage == StageKind::One
            && config.stage1.ed_init
            && let Some(spatial) = model.spatial.as_mut()
        {
            let path = config.stage1.vqvae_from.join(crate::run_dir::VQVAE_WEIGHTS_FILE);
            let mut store = SafetensorsStore::from_file(&path);
            let result = spatial.occ.load_from(&mut store).map_err(|e| {
                anyhow::anyhow!("{}: cannot load the VQ-VAE (ED initialisation): {e}", path.display())
            })?;
            applied_fully(result, &path)
                .context("ED initialisation: the VQ-VAE run does not fit `vqvae.model`")?;
        }
    }
    Ok((model.freeze(stage.run_config(config).freeze), tokenizer, vlm))
}

/// Runs a stage; returns what it wrote to `report.json`.
pub fn run(args: &StageArgs) -> Result<StageReport> {
    let stage = args.stage;
    let from = stage1_run(args)?;
    let mut data = None;
    let keep = |c: &TrainConfig| stage.run_config(c).keep_checkpoints;
    let setup = setup(args.config.as_deref(), &args.out, args.resume, keep, |config, path| {
        data = Some(check_stage(config, path, args, from.as_deref())?);
        Ok(())
    })?;
    let StageData { dataset, train: corpus, val } = data.expect("loaded by the check");
    let from = starting_point(stage, &setup, from)?;
    let config = setup.config.clone();
    let sc = stage.run_config(&config).clone();
    let tasks = corpus.weighted_tasks(&sc.mix)?;

    let inference = args.backend.device()?;
    let device = match sc.gradient_checkpointing {
        true => inference.clone().autodiff().gradient_checkpointing(),
        false => inference.clone().autodiff(),
    };
    let (model, tokenizer, vlm) = build(&setup, from.as_deref(), stage, &corpus, &device)?;
    let processor = model::span_nav::image_processor(&vlm);
    let mut optimizer: ModuleOptimizer = FusedAdamW::init(sc.optim.weight_decay as f32);
    let mut start = 0;
    if let Some(checkpoint) = &setup.resume_from {
        let state = TrainState::load(checkpoint)?;
        if state.seed != config.seed {
            bail!("{}: seed {} differs from the config's {}", checkpoint.display(), state.seed, config.seed);
        }
        let path = checkpoint.join(OPTIMIZER_FILE);
        optimizer = optimizer
            .load(&path)
            .with_context(|| format!("{}: cannot load the optimizer", path.display()))?;
        start = state.step;
    }
    let total = sc.steps;
    let end = args.max_steps.map_or(total, |m| m.min(total));
    let schedule = sc.optim.schedule(total);
    let mut metrics = setup.run.metrics(setup.resume_from.as_ref().map(|_| start))?;
    let config_text = std::fs::read_to_string(setup.run.config_path())?;
    let inputs = Inputs {
        dataset: &dataset,
        corpus: &corpus,
        tokenizer: &tokenizer,
        processor: &processor,
        no_occupancy: &sc.no_occupancy_tasks,
    };
    let name = format!("stage{}", stage.number());
    let bar = step_bar(start, end);
    bar.set_prefix(name.clone());
    let mut window = match &setup.resume_from {
        Some(checkpoint) => Window::load(checkpoint)?,
        None => Window::default(),
    };
    // A resumed run's report reads the windows already in its log, as an uninterrupted run's.
    let (first, last) = metrics.train_losses()?;
    let mut summary = Summary { first, last: last.unwrap_or_default(), ..Summary::default() };
    let mut parts = StepParts::default();
    let stepper = StageStep { inputs, stage, run: &sc, tasks, span_nav: &config.span_nav, seed: config.seed };
    let model = std::thread::scope(|scope| -> Result<SpanNav> {
        let mut model = model;
        let reads = ahead(scope, start..end, PREFETCH_STEPS, |step| stepper.read(step));
        for step in start..end {
            let started = Instant::now();
            let (micros, read_seconds) = reads.next()?;
            parts.data += read_seconds;
            parts.wait += started.elapsed().as_secs_f64();
            let rows: u64 = micros.iter().map(|m| m.rows()).sum();
            let lr = schedule.lr(step);
            let (trained, terms, grad_norm) = match stepper.train(
                model,
                &mut optimizer,
                micros,
                lr,
                &mut parts,
            )? {
                Stepped::Done { model, terms, grad_norm } => (*model, terms, grad_norm),
                Stepped::NonFinite { term, value } => {
                    let kept = setup.run.checkpoints(sc.keep_checkpoints).latest()?;
                    bail!(
                        "step {}: the loss term `{term}` is {value}; stopping with nothing written for this step (last \
                         good checkpoint: {}). Lower `{name}.optim.lr` / `{name}.head_lr` or raise `{name}.optim.grad_clip`.",
                        step + 1,
                        kept.map_or("none".to_owned(), |(_, p)| p.display().to_string())
                    );
                }
            };
            model = trained;
            terms.iter().for_each(|t| window.add(t));
            window.rows += rows;
            let seconds = started.elapsed().as_secs_f64();
            summary.seconds += seconds;
            window.seconds += seconds;
            let done = step + 1;
            if done % sc.log_every == 0 || done == end {
                window.flush(done, lr, grad_norm, &mut metrics, &bar, &mut summary)?;
            }
            if done % sc.checkpoint_every == 0 || done == end {
                let state = TrainState { step: done, epoch: 0, batch_in_epoch: done, seed: config.seed };
                save_checkpoint(
                    &setup.run,
                    sc.keep_checkpoints,
                    &state,
                    &config_text,
                    (&model, &optimizer),
                    &window,
                )?;
            }
            bar.inc(1);
        }
        Ok(model)
    })?;
    bar.finish_and_clear();
    let trained = model.valid();
    data::durable::write_with(&setup.run.root().join(MODEL_FILE), |tmp| {
        trained.clone().save_file(tmp).map_err(|e| std::io::Error::other(e.to_string()))
    })
    .context("writing the final model")?;
    let val_inputs = Inputs { corpus: &val, ..stepper.inputs };
    let evaluation = validate(&trained, &val_inputs, &config, &sc, &inference)?;
    let report = StageReport {
        stage: stage.number(),
        backend: args.backend,
        steps: end.max(start),
        total_steps: total,
        train_seconds: summary.seconds,
        samples_per_second: summary.samples_per_second(),
        seconds_by_part: parts,
        first_losses: summary.first.unwrap_or_default(),
        last_losses: summary.last,
        val_act: evaluation.act,
        val_act_teacher: evaluation.act_teacher,
        val_occ: evaluation.occ,
        val_iou: evaluation.iou,
        val_latent: evaluation.latent,
        val_latent_constant: evaluation.latent_constant,
        val_qa: evaluation.qa,
        val_stop: evaluation.stop,
    };
    let mut record = serde_json::Map::new();
    record.insert("kind".into(), json!("val"));
    record.insert("step".into(), json!(report.steps));
    record.insert("act".into(), json!(report.val_act));
    record.insert("act_teacher".into(), json!(report.val_act_teacher));
    record.insert("occ".into(), json!(report.val_occ));
    record.insert("iou".into(), json!(report.val_iou));
    record.insert("latent".into(), json!(report.val_latent));
    record.insert("latent_constant".into(), json!(report.val_latent_constant));
    record.insert("qa".into(), json!(report.val_qa));
    record.insert("stop".into(), json!(report.val_stop));
    // A run resumed at its last step may find this record written by the killed invocation.
    if !(start == end && metrics.has_record("val", report.steps)?) {
        metrics.append(&record.into())?;
    }
    setup.run.finish(&report, &["loss", "occ", "latent", "act", "act_mode", "qa", "vq", "stop"])?;
    Ok(report)
}

struct Validation {
    act: f64,
    act_teacher: Option<f64>,
    occ: Option<f64>,
    iou: Option<f64>,
    latent: Option<f64>,
    latent_constant: Option<f64>,
    qa: Option<f64>,
    stop: Option<f64>,
}

/// Per-cell running sums of latent maps `[C_z, x, y]`, for the best constant map's error.
#[derive(Default)]
struct LatentSpread {
    /// `(Σ z, Σ z²)` over the maps added.
    sums: Option<(Tensor<3>, Tensor<3>)>,
    maps: usize,
}

impl LatentSpread {
    /// Adds the maps `[A, C_z, x, y]`.
    fn add(&mut self, maps: &Tensor<4>) {
        let [a, c, x, y] = maps.dims();
        let sum = maps.clone().sum_dim(0).reshape([c, x, y]);
        let squares = maps.clone().powi_scalar(2).sum_dim(0).reshape([c, x, y]);
        self.sums = Some(match self.sums.take() {
            Some((s, q)) => (s + sum, q + squares),
            None => (sum, squares),
        });
        self.maps += a;
    }

    /// The mean squared error of the per-cell mean of the maps added, against them: the lowest
    /// `L_latent` of any prediction that ignores its inputs, on these maps.
    fn constant_error(&self) -> Option<f64> {
        let (sum, squares) = self.sums.clone()?;
        let n = self.maps as f64;
        let mean = sum.div_scalar(n);
        let variance = squares.div_scalar(n) - mean.powi_scalar(2);
        Some(f64::from(variance.mean().into_scalar::<f32>()))
    }
}

/// Validation means on `val_rows` rows: `L_act` planned as at inference (student forcing) and,
/// where every row of a batch has occupancy, with the action reading `Enc(O_GT)` instead
/// (teacher forcing: what perfect perception would give); `L_occ`, occupied IoU and `L_latent`
/// of the annotated rows, with the best constant map's `L_latent` on the same rows; `L_qa`.
fn validate(
    model: &SpanNav,
    inputs: &Inputs,
    config: &TrainConfig,
    sc: &StageRun,
    device: &Device,
) -> Result<Validation> {
    let tasks = inputs
        .corpus
        .weighted_tasks(&sc.mix)
        .or_else(|_| inputs.corpus.weighted_tasks(&Default::default()))?;
    // Validation draws from its own stream, the same at the end of every run of a config.
    let mut rng = batch_rng(config.seed, u64::MAX, 0);
    let (mut act, mut occ, mut latent, mut batches, mut occ_batches) = (0.0, 0.0, 0.0, 0usize, 0usize);
    let (mut act_teacher, mut teacher_batches) = (0.0, 0usize);
    let mut stop = None;
    let mut iou = IouCounts::default();
    let mut spread = LatentSpread::default();
    let host = |t: Tensor<1>| f64::from(t.into_scalar::<f32>());
    let mut done = 0;
    while done < sc.val_rows {
        let n = sc.batch_size.min(sc.val_rows - done);
        let drawn = inputs.corpus.draw_nav(&tasks, &config.span_nav.history, n, 0.0, &mut rng);
        let nav = inputs.nav(model, &drawn, device)?;
        let out = model.forward(&nav.inputs, nav.occupancy.as_ref(), Forcing::Student)?;
        act += host(super::losses::action_loss(&out.trajectory, &nav.trajectories));
        if let Some(logits) = &out.stop_logits {
            let labels = stop_labels(&nav.trajectories, config.span_nav.action_head.stop_radius);
            *stop.get_or_insert(0.0) += host(stop_loss(logits, labels));
        }
        // With occupancy passed in, the forward returns its target `Enc(O_GT)` too.
        if let (Some(logits), Some(z_out), Some(target), Some(o)) =
            (&out.occupancy_logits, &out.z_out, &out.z_target, &nav.occupancy)
        {
            occ += host(occupancy_loss(logits, Some(o)));
            iou.add(super::losses::rows(logits.clone(), &o.rows), o.grids.clone());
            latent += host(latent_loss(z_out, Some(target), Some(o)));
            spread.add(target);
            occ_batches += 1;
            if config.span_nav.cot && o.rows.len() == n {
                let teacher = model.forward(&nav.inputs, Some(o), Forcing::Teacher)?;
                act_teacher += host(super::losses::action_loss(&teacher.trajectory, &nav.trajectories));
                teacher_batches += 1;
            }
        }
        batches += 1;
        done += n;
    }
    let qa = if sc.qa_batch_size > 0 && !inputs.corpus.qa.is_empty() {
        let rows = inputs.corpus.draw_qa(sc.val_rows.min(inputs.corpus.qa.len()).max(1), &mut rng);
        let mut total = 0.0;
        let chunks: Vec<&[usize]> = rows.chunks(sc.qa_batch_size).collect();
        for chunk in &chunks {
            total += host(qa_loss(&model.qa_forward(&inputs.qa(model, chunk, device)?)?));
        }
        Some(total / chunks.len() as f64)
    } else {
        None
    };
    Ok(Validation {
        act: act / batches.max(1) as f64,
        act_teacher: (teacher_batches > 0).then(|| act_teacher / teacher_batches as f64),
        occ: (occ_batches > 0).then(|| occ / occ_batches as f64),
        iou: (occ_batches > 0).then(|| iou.iou()),
        latent: (occ_batches > 0).then(|| latent / occ_batches as f64),
        latent_constant: spread.constant_error(),
        qa,
        stop: stop.map(|s: f64| s / batches.max(1) as f64),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::Distribution;

    #[test]
    fn the_constant_maps_error_is_the_per_cell_variance_over_every_batch() {
        let device = Device::flex();
        let batches: Vec<Tensor<4>> =
            [3, 2].map(|a| Tensor::random([a, 2, 3, 2], Distribution::Normal(0.5, 2.0), &device)).into();
        let mut spread = LatentSpread::default();
        assert_eq!(spread.constant_error(), None);
        batches.iter().for_each(|b| spread.add(b));
        // Brute force: the per-cell mean of all five maps, then the mean squared error to it.
        let all: Vec<f32> = Tensor::cat(batches, 0).into_data().try_to_vec::<f32>().unwrap();
        let cells = 2 * 3 * 2;
        let mean: Vec<f64> =
            (0..cells).map(|c| (0..5).map(|m| f64::from(all[m * cells + c])).sum::<f64>() / 5.0).collect();
        let error = (0..5 * cells).map(|i| (f64::from(all[i]) - mean[i % cells]).powi(2)).sum::<f64>()
            / (5 * cells) as f64;
        let got = spread.constant_error().unwrap();
        assert!((got - error).abs() < 1e-4 * error, "{got} vs {error}");
    }
}
