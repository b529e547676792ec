//! The training config file (`configs/tiny.toml`): the dataset, the seed, and one table per
//! `train` subcommand. Every table has defaults; unknown keys are errors.

use std::path::PathBuf;

use data::config::{Invalid, Validate};
use occ_vqvae::model::VqVaeConfig;
use occ_vqvae::pretrain::LossWeights;
use serde::{Deserialize, Serialize};

use crate::optim::OptimConfig;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainConfig {
    /// Dataset directory (format v1), relative to the working directory.
    pub dataset: PathBuf,
    /// Fixes model initialisation, data order and every random choice of a run.
    #[serde(default = "default_seed")]
    pub seed: u64,
    #[serde(default)]
    pub vqvae: VqVaeRun,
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

impl Validate for VqVaeRun {
    fn validate(&self) -> Result<(), Invalid> {
        let counts = [
            ("batch_size", self.batch_size as u64),
            ("epochs", self.epochs),
            ("log_every", self.log_every),
            ("checkpoint_every", self.checkpoint_every),
            ("keep_checkpoints", self.keep_checkpoints as u64),
        ];
        for (key, n) in counts {
            if n == 0 {
                return Err(Invalid::new(key, "expected at least 1"));
            }
        }
        self.model.validate().map_err(|e| e.within("model"))?;
        self.loss.validate().map_err(|e| e.within("loss"))?;
        self.optim.validate().map_err(|e| e.within("optim"))
    }
}

impl Validate for TrainConfig {
    fn validate(&self) -> Result<(), Invalid> {
        if self.dataset.as_os_str().is_empty() {
            return Err(Invalid::new("dataset", "expected a dataset directory"));
        }
        self.vqvae.validate().map_err(|e| e.within("vqvae"))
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
    }
}
