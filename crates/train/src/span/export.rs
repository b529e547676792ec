//! `train export --from RUN --out DIR`: a stage run's final weights as the deployable bundle of
//! `model::span_nav::bundle` (HF names for the VLM, the VQ-VAE decoder, the tokenizer), which
//! `crates/model` loads without this crate.

use std::path::Path;

use anyhow::{Context, Result, bail};
use burn::prelude::*;
use data::config::load_toml;
use data::dataset::{MANIFEST_FILE, Manifest};
use model::qwen3vl::Qwen3VlConfig;
use model::span_nav::{Robot, SpanNav, save_bundle};

use super::trainer::{TOKENIZER_FILE, VLM_CONFIG_FILE};
use crate::config::TrainConfig;
use crate::run_dir::{CONFIG_FILE, MODEL_FILE};

/// Writes the bundle of run `from` to `out` (a new directory; written to `out.partial` and
/// renamed, so a failed export leaves nothing behind). The bundle records the robot (cameras and
/// grid) from the manifest of the run's dataset, which must still be where the run's config says.
pub fn export(from: &Path, out: &Path) -> Result<()> {
    // `report.json` is written last: without it the run did not finish.
    for file in [CONFIG_FILE, MODEL_FILE, TOKENIZER_FILE, VLM_CONFIG_FILE, crate::run_dir::REPORT_FILE] {
        if !from.join(file).is_file() {
            bail!("{}: no {file}; is it a finished `train stage1` or `train stage2` run?", from.display());
        }
    }
    if out.exists() {
        bail!("{}: already exists; export into a new directory", out.display());
    }
    let config: TrainConfig = load_toml(&from.join(CONFIG_FILE))?;
    let vlm = Qwen3VlConfig::load(&from.join(VLM_CONFIG_FILE))?;
    let manifest = Manifest::load(&config.dataset.join(MANIFEST_FILE)).with_context(|| {
        format!("{}: the bundle records the cameras and grid of the run's dataset", from.display())
    })?;
    let robot = Robot { cameras: manifest.cameras, grid: manifest.grid };
    let device = Device::flex();
    let weights = from.join(MODEL_FILE);
    let model = SpanNav::new(&config.span_nav, &vlm, &config.vqvae.model, &device)
        .try_load_file(&weights)
        .with_context(|| format!("{}: cannot load the model", weights.display()))?;
    let name = out.file_name().and_then(|n| n.to_str()).context("--out needs a directory name")?;
    let partial = out.with_file_name(format!("{name}.partial"));
    if partial.exists() {
        std::fs::remove_dir_all(&partial).with_context(|| format!("{}: cannot remove", partial.display()))?;
    }
    save_bundle(&model, &config.vqvae.model, &robot, &from.join(TOKENIZER_FILE), &partial)?;
    data::durable::sync_tree(&partial)?;
    std::fs::rename(&partial, out)
        .with_context(|| format!("{}: cannot rename to {}", partial.display(), out.display()))
}
