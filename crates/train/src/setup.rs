//! Starting or resuming a run, shared by every `train` subcommand: the config as given (new run)
//! or as the run directory holds it (`--resume`, where a given config must be equal), checks of
//! user input before the run directory exists, and the checkpoint to resume from.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use data::config::load_toml;
use data::dataset::{Dataset, Fingerprint};

use crate::config::TrainConfig;
use crate::run_dir::RunDir;

/// The run's config, directory and starting point.
pub struct Setup {
    pub config: TrainConfig,
    /// Where the config came from (for errors).
    pub config_path: PathBuf,
    pub run: RunDir,
    /// The latest checkpoint when resuming (`None` for a new run, and for a resumed one that was
    /// stopped before its first checkpoint, which starts again from step 0).
    pub resume_from: Option<PathBuf>,
}

/// Opens or creates the run in `out`. `keep` picks the run's `keep_checkpoints`; `check` runs on
/// the config (and its path) before anything is written. `resume` on a run with no checkpoint
/// starts it again from step 0 with the config it holds, as a new run with that config would.
pub fn setup(
    config: Option<&Path>,
    out: &Path,
    resume: bool,
    keep: impl Fn(&TrainConfig) -> usize,
    check: impl FnOnce(&TrainConfig, &Path) -> Result<()>,
) -> Result<Setup> {
    if resume {
        let run = RunDir::open(out)?;
        let config_path = run.config_path();
        let used: TrainConfig = load_toml(&config_path)?;
        if let Some(given) = config {
            let config: TrainConfig = load_toml(given)?;
            if config != used {
                bail!(
                    "{}: differs from {}, the config the run started with; resume without --config or with that file",
                    given.display(),
                    config_path.display()
                );
            }
        }
        check(&used, &config_path)?;
        run.check_dataset(&used.dataset, &fingerprint(&used, &config_path)?)?;
        let resume_from = match run.checkpoints(keep(&used)).latest()? {
            Some((_, checkpoint)) => Some(checkpoint),
            None => {
                // Stopped before its first checkpoint: nothing to keep but the config.
                run.clear_outputs()?;
                None
            }
        };
        Ok(Setup { config: used, config_path, run, resume_from })
    } else {
        let config_path = config.context("--config is required to start a run")?.to_owned();
        let config: TrainConfig = load_toml(&config_path)?;
        check(&config, &config_path)?;
        let fingerprint = fingerprint(&config, &config_path)?;
        let run = RunDir::create(out)?;
        run.write_config(&toml::to_string(&config)?)?;
        run.write_dataset_fingerprint(&fingerprint)?;
        Ok(Setup { config, config_path, run, resume_from: None })
    }
}

/// The fingerprint of the config's dataset, with the config's key in the error.
fn fingerprint(config: &TrainConfig, config_path: &Path) -> Result<Fingerprint> {
    Fingerprint::of(&config.dataset).with_context(|| format!("{}: key `dataset`", config_path.display()))
}

/// The config's dataset, opened with the config's key in the error.
pub fn open_dataset(config: &TrainConfig, config_path: &Path) -> Result<Dataset> {
    Dataset::open(&config.dataset).with_context(|| format!("{}: key `dataset`", config_path.display()))
}

/// The dataset must have the grid the VQ-VAE is built for.
pub fn check_grid(config: &TrainConfig, config_path: &Path, dataset: &Dataset) -> Result<()> {
    let [z, x, y] = dataset.manifest().grid.shape_zxy();
    let model = &config.vqvae.model;
    if model.height_slices != z || model.grid != [x, y] {
        bail!(
            "{}: key `vqvae.model`: height_slices = {} and grid = {:?}, but dataset {} has {z} height slices \
             and a [{x}, {y}] grid",
            config_path.display(),
            model.height_slices,
            model.grid,
            dataset.root().display()
        );
    }
    Ok(())
}
