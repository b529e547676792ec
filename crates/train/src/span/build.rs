//! Building a stage's run: the stage-1 run a stage 2 starts from (`from.json`), the checks of the
//! config and the data before the run directory exists, and the model: the VLM (random, from
//! `[vlm] weights`, or the stage-1 run's), the VQ-VAE's weights, the tokenizer, freezing.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use burn::module::Module;
use burn::prelude::*;
use burn::store::{ModuleSnapshot, SafetensorsStore};
use data::dataset::Dataset;
use model::qwen3vl::Qwen3VlConfig;
use model::qwen3vl::load::{Checkpoint, load_weights};
use model::qwen3vl::tokenizer::Tokenizer;
use model::span_nav::{SpanNav, applied_fully};

use super::losses::StageKind;
use super::samples::Corpus;
use super::tokenizer::train_tokenizer;
use super::trainer::{StageArgs, TOKENIZER_FILE, VLM_CONFIG_FILE};
use crate::config::TrainConfig;
use crate::run_dir::MODEL_FILE;
use crate::run_dir::write_atomic;
use crate::setup::{Setup, check_grid, open_dataset};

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
pub(super) fn stage1_run(args: &StageArgs) -> Result<Option<PathBuf>> {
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

pub(super) fn check_finished_stage1(from: &Path) -> Result<()> {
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
pub(super) fn starting_point(
    stage: StageKind,
    setup: &Setup,
    from: Option<PathBuf>,
) -> Result<Option<PathBuf>> {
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
pub(super) struct StageData {
    pub(super) dataset: Dataset,
    pub(super) train: Corpus,
    pub(super) val: Corpus,
}

/// Everything a stage checks on user input before its run directory exists; the data it loads
/// on the way.
pub(super) fn check_stage(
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
    if sc.stop_goal_redraw > 0.0 && !config.span_nav.goal_each_step {
        bail!(
            "{}: key `stage{}.stop_goal_redraw` = {} needs `span_nav.goal_each_step = true` (the goal it redraws is the one each step's prompt restates)",
            config_path.display(),
            args.stage.number(),
            sc.stop_goal_redraw
        );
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
pub(super) fn build(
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
