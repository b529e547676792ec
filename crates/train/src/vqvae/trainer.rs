//! The `train vqvae` loop: batches from the training split in a per-epoch shuffled order, AdamW
//! with warmup + cosine, global-norm clipping, dead-code re-initialisation, validation IoU each
//! epoch, atomic checkpoints and an exact `--resume`.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use burn::module::Module;
use burn::prelude::*;
use burn::store::{ModuleSnapshot, SafetensorsStore};
use data::dataset::Dataset;
use model::backend::BackendKind;
use occ_vqvae::model::OccVqVae;
use occ_vqvae::pretrain::{Evaluation, LossWeights, Pretrainer, StepLosses};
use serde::{Deserialize, Serialize};
use serde_json::json;

use super::samples::{epoch_order, occupancy_batch, occupancy_by_split, split_samples};
use crate::checkpoint::TrainState;
use crate::clip::clip_global_norm;
use crate::config::TrainConfig;
use crate::progress::step_bar;
use crate::run_dir::{MetricsLog, RunDir, VQVAE_WEIGHTS_FILE};
use crate::setup::{Setup, check_grid, open_dataset, setup};
use crate::window::Window;

const MODEL_CHECKPOINT: &str = "model.bpk";
const OPTIMIZER_CHECKPOINT: &str = "optimizer.bpk";
/// Code choices since the last dead-code re-initialisation, so a resumed run re-initialises
/// exactly the codes the uninterrupted one would.
const CODE_COUNTS_CHECKPOINT: &str = "code_counts.json";

/// What `train vqvae` was asked to do.
#[derive(Debug, Clone)]
pub struct VqVaeArgs {
    /// The config file; required for a new run, optional with `resume` (then it must equal the
    /// run's `config.toml`).
    pub config: Option<PathBuf>,
    pub out: PathBuf,
    pub backend: BackendKind,
    /// Stop once this many steps are done (the schedule stays that of the full run).
    pub max_steps: Option<u64>,
    pub resume: bool,
}

/// `report.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct VqVaeReport {
    pub backend: BackendKind,
    pub steps: u64,
    pub total_steps: u64,
    pub epochs: f64,
    pub train_samples: usize,
    pub val_samples: usize,
    /// Wall time of this invocation's training steps (validation excluded), seconds.
    pub train_seconds: f64,
    pub samples_per_second: f64,
    pub val_loss: f32,
    pub val_bce: f32,
    pub val_lovasz: f32,
    pub val_vq: f32,
    /// Occupied-class IoU of the decoded continuous latent.
    pub val_iou: f64,
    /// Occupied-class IoU of the decoded quantized latent.
    pub val_iou_quantized: f64,
    pub val_free_iou: f64,
    pub val_free_iou_quantized: f64,
    /// Mean of the occupied and free IoU.
    pub val_miou: f64,
    pub val_miou_quantized: f64,
    pub codebook_perplexity: f64,
    pub codebook_usage: f64,
}

/// Validation of `model` over `samples` in batches of `batch_size`.
fn validate(
    model: &OccVqVae,
    weights: &LossWeights,
    dataset: &Dataset,
    samples: &[u64],
    batch_size: usize,
    device: &Device,
) -> Result<Evaluation> {
    let mut evaluation = Evaluation::default();
    for batch in samples.chunks(batch_size) {
        evaluation.add(model, weights, occupancy_batch(dataset, batch, device)?);
    }
    Ok(evaluation)
}

fn losses_json(prefix: &str, l: &StepLosses) -> serde_json::Map<String, serde_json::Value> {
    let mut map = serde_json::Map::new();
    for (name, v) in [("loss", l.loss), ("bce", l.bce), ("lovasz", l.lovasz), ("vq", l.vq)] {
        map.insert(format!("{prefix}{name}"), json!(v));
    }
    map
}

fn log_validation(log: &mut MetricsLog, step: u64, epoch: u64, e: &Evaluation) -> Result<()> {
    let mut record = losses_json("", &e.mean_losses());
    record.insert("kind".into(), json!("val"));
    record.insert("step".into(), json!(step));
    record.insert("epoch".into(), json!(epoch));
    for (name, v) in [
        ("iou", e.continuous.iou()),
        ("iou_quantized", e.quantized.iou()),
        ("free_iou", e.continuous.free_iou()),
        ("free_iou_quantized", e.quantized.free_iou()),
        ("codebook_perplexity", e.codebook_perplexity()),
        ("codebook_usage", e.codebook_usage()),
    ] {
        record.insert(name.into(), json!(v));
    }
    log.append(&record.into())
}

/// A checkpoint of the run: weights, optimizer state, `state.json`, code counts, the logging
/// window it was taken in, and the run's `config.toml` (`config_text`).
struct CheckpointContents<'a> {
    pretrainer: &'a Pretrainer,
    state: &'a TrainState,
    code_counts: &'a [u64],
    window: &'a Window,
    config_text: &'a str,
}

fn save_checkpoint(run: &RunDir, keep: usize, contents: CheckpointContents) -> Result<()> {
    let CheckpointContents { pretrainer, state, code_counts, window, config_text } = contents;
    run.checkpoints(keep).save(state.step, |dir| {
        pretrainer.model.clone().save_file(dir.join(MODEL_CHECKPOINT))?;
        pretrainer.optimizer.save(dir.join(OPTIMIZER_CHECKPOINT))?;
        state.save(dir)?;
        std::fs::write(dir.join(CODE_COUNTS_CHECKPOINT), serde_json::to_string(code_counts)?)?;
        window.save(dir)?;
        std::fs::write(dir.join(crate::run_dir::CONFIG_FILE), config_text)?;
        Ok(())
    })?;
    Ok(())
}

/// Runs `train vqvae`; returns what it wrote to `report.json`.
pub fn run(args: &VqVaeArgs) -> Result<VqVaeReport> {
    let mut opened: Option<Dataset> = None;
    let keep = |c: &TrainConfig| c.vqvae.keep_checkpoints;
    let Setup { config, config_path, run, resume_from } =
        setup(args.config.as_deref(), &args.out, args.resume, keep, |config, path| {
            let dataset = open_dataset(config, path)?;
            check_grid(config, path, &dataset)?;
            opened = Some(dataset);
            Ok(())
        })?;
    let dataset = opened.expect("opened by the check");
    let vq = &config.vqvae;
    let splits: BTreeMap<String, Vec<u64>> = occupancy_by_split(&dataset)?;
    let train = split_samples(&splits, "train", &dataset)?;
    let val = split_samples(&splits, "val", &dataset)?;
    if train.len() < vq.batch_size {
        bail!(
            "{}: key `vqvae.batch_size` = {} exceeds the {} training samples of {}",
            config_path.display(),
            vq.batch_size,
            train.len(),
            dataset.root().display()
        );
    }
    let steps_per_epoch = (train.len() / vq.batch_size) as u64;
    let total_steps = vq.steps.unwrap_or(steps_per_epoch * vq.epochs);
    let end = args.max_steps.map_or(total_steps, |m| m.min(total_steps));
    let schedule = vq.optim.schedule(total_steps);

    let inference = args.backend.device()?;
    let device = inference.clone().autodiff();
    device.seed(config.seed);
    // Parameters initialise lazily from the device's generator: draw them all now, right after
    // seeding, so nothing else that draws numbers can change them.
    let model = vq.model.init(&device).materialize();
    let mut pretrainer = Pretrainer::adamw(model, vq.loss.clone(), vq.optim.weight_decay);
    let mut start = 0;
    let mut code_counts = vec![0u64; vq.model.codes];
    if let Some(checkpoint) = &resume_from {
        let state = TrainState::load(checkpoint)?;
        if state.seed != config.seed {
            bail!("{}: seed {} differs from the config's {}", checkpoint.display(), state.seed, config.seed);
        }
        let model_path = checkpoint.join(MODEL_CHECKPOINT);
        pretrainer.model = pretrainer
            .model
            .try_load_file(&model_path)
            .with_context(|| format!("{}: cannot load the model", model_path.display()))?;
        let optimizer_path = checkpoint.join(OPTIMIZER_CHECKPOINT);
        pretrainer.optimizer = pretrainer
            .optimizer
            .load(&optimizer_path)
            .with_context(|| format!("{}: cannot load the optimizer state", optimizer_path.display()))?;
        let counts_path = checkpoint.join(CODE_COUNTS_CHECKPOINT);
        let text = std::fs::read_to_string(&counts_path)
            .with_context(|| format!("{}: cannot read", counts_path.display()))?;
        code_counts =
            serde_json::from_str(&text).ok().filter(|c: &Vec<u64>| c.len() == vq.model.codes).with_context(
                || format!("{}: expected a list of {} code counts", counts_path.display(), vq.model.codes),
            )?;
        start = state.step;
    }
    let mut metrics = run.metrics(resume_from.as_ref().map(|_| start))?;
    let config_text = std::fs::read_to_string(run.config_path())
        .with_context(|| format!("{}: cannot read", run.config_path().display()))?;

    let bar = step_bar(start, end);
    bar.set_prefix("vqvae");
    let mut order = (u64::MAX, Vec::new());
    // A resumed run's first record covers the same steps as the uninterrupted run's.
    let mut window = match &resume_from {
        Some(checkpoint) => Window::load(checkpoint)?,
        None => Window::default(),
    };
    let mut train_seconds = 0.0;
    let mut last_validation: Option<(u64, Evaluation)> = None;
    for step in start..end {
        let (epoch, in_epoch) = (step / steps_per_epoch, step % steps_per_epoch);
        if order.0 != epoch {
            order = (epoch, epoch_order(&train, config.seed, epoch));
        }
        let at = in_epoch as usize * vq.batch_size;
        let batch = occupancy_batch(&dataset, &order.1[at..at + vq.batch_size], &device)?;
        let started = Instant::now();
        let mut out = pretrainer.gradients(batch.clone());
        let grad_norm = clip_global_norm(&pretrainer.model, &mut out.grads, vq.optim.grad_clip);
        let lr = schedule.lr(step);
        pretrainer.apply(out.grads, lr);
        code_counts.iter_mut().zip(&out.code_counts).for_each(|(total, k)| *total += k);
        let done = step + 1;
        if vq.reinit_dead_every > 0 && done % vq.reinit_dead_every == 0 {
            let z = pretrainer.model.encode(batch);
            let codebook =
                pretrainer.model.quantizer.clone().reinit_dead(&code_counts, z, config.seed ^ done);
            pretrainer.model.quantizer = codebook;
            code_counts.fill(0);
        }
        let seconds = started.elapsed().as_secs_f64();
        train_seconds += seconds;
        let l = &out.losses;
        window.add(&[
            ("loss", f64::from(l.loss)),
            ("bce", f64::from(l.bce)),
            ("lovasz", f64::from(l.lovasz)),
            ("vq", f64::from(l.vq)),
            ("grad_norm", grad_norm),
        ]);
        window.rows += vq.batch_size as u64;
        window.seconds += seconds;
        if !out.losses.loss.is_finite() {
            bail!("step {done}: the loss is {} (lr {lr:e}); lower `vqvae.optim.lr`", out.losses.loss);
        }

        if done % vq.log_every == 0 || done == end {
            let means = window.means();
            let rate = window.rows as f64 / window.seconds.max(1e-9);
            let mut record: serde_json::Map<String, serde_json::Value> =
                means.iter().map(|(k, v)| (k.clone(), json!(v))).collect();
            record.insert("kind".into(), json!("train"));
            record.insert("step".into(), json!(done));
            record.insert("epoch".into(), json!(epoch));
            record.insert("lr".into(), json!(lr));
            record.insert("samples_per_second".into(), json!(rate));
            metrics.append(&record.into())?;
            let term = |k: &str| means.get(k).copied().unwrap_or(f64::NAN);
            bar.set_message(format!(
                "loss {:.4} (bce {:.4} lovasz {:.4} vq {:.4})  {rate:.1} samples/s",
                term("loss"),
                term("bce"),
                term("lovasz"),
                term("vq")
            ));
            window = Window::default();
        }
        if in_epoch + 1 == steps_per_epoch {
            let evaluation = validate(
                &pretrainer.model.valid(),
                &pretrainer.weights,
                &dataset,
                &val,
                vq.batch_size,
                &inference,
            )?;
            log_validation(&mut metrics, done, epoch, &evaluation)?;
            bar.println(format!(
                "epoch {epoch}: val IoU {:.4} continuous, {:.4} quantized",
                evaluation.continuous.iou(),
                evaluation.quantized.iou()
            ));
            last_validation = Some((done, evaluation));
        }
        let state = TrainState {
            step: done,
            epoch: done / steps_per_epoch,
            batch_in_epoch: done % steps_per_epoch,
            seed: config.seed,
        };
        if done % vq.checkpoint_every == 0 || done == end {
            let contents = CheckpointContents {
                pretrainer: &pretrainer,
                state: &state,
                code_counts: &code_counts,
                window: &window,
                config_text: &config_text,
            };
            save_checkpoint(&run, vq.keep_checkpoints, contents)?;
        }
        bar.inc(1);
    }
    bar.finish_and_clear();
    let steps = end.max(start);
    let evaluation = match last_validation {
        Some((at, e)) if at == steps => e,
        _ => {
            let e = validate(
                &pretrainer.model.valid(),
                &pretrainer.weights,
                &dataset,
                &val,
                vq.batch_size,
                &inference,
            )?;
            // Resumed at the last step: the killed invocation may have logged it already.
            if !metrics.has_record("val", steps)? {
                log_validation(&mut metrics, steps, steps / steps_per_epoch, &e)?;
            }
            e
        }
    };
    let weights = run.root().join(VQVAE_WEIGHTS_FILE);
    let trained = pretrainer.model.valid();
    data::durable::write_with(&weights, |tmp| {
        // burn's default header metadata is a hash map, in another order at each save: one entry
        // keeps the file a function of the weights (runs compare by hash, `cargo xtask chaos`).
        trained
            .save_into(
                &mut SafetensorsStore::from_file(tmp)
                    .overwrite(true)
                    .clear_metadata()
                    .metadata("producer", "span-nav"),
            )
            .map_err(|e| std::io::Error::other(e.to_string()))
    })
    .context("cannot write the final weights")?;
    let losses = evaluation.mean_losses();
    let executed = (steps - start) as usize * vq.batch_size;
    let report = VqVaeReport {
        backend: args.backend,
        steps,
        total_steps,
        epochs: steps as f64 / steps_per_epoch as f64,
        train_samples: train.len(),
        val_samples: val.len(),
        train_seconds,
        samples_per_second: if train_seconds > 0.0 { executed as f64 / train_seconds } else { 0.0 },
        val_loss: losses.loss,
        val_bce: losses.bce,
        val_lovasz: losses.lovasz,
        val_vq: losses.vq,
        val_iou: evaluation.continuous.iou(),
        val_iou_quantized: evaluation.quantized.iou(),
        val_free_iou: evaluation.continuous.free_iou(),
        val_free_iou_quantized: evaluation.quantized.free_iou(),
        val_miou: (evaluation.continuous.iou() + evaluation.continuous.free_iou()) / 2.0,
        val_miou_quantized: (evaluation.quantized.iou() + evaluation.quantized.free_iou()) / 2.0,
        codebook_perplexity: evaluation.codebook_perplexity(),
        codebook_usage: evaluation.codebook_usage(),
    };
    run.finish(&report, &["loss", "bce", "lovasz", "vq"])?;
    Ok(report)
}
