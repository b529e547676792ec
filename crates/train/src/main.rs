//! `train`: `cargo run --release -p train -- vqvae --config configs/tiny.toml --out runs/vqvae`;
//! `vlm-pretrain`, `stage1`, `stage2` and `export` likewise (`docs/training.md`).

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Result;
use clap::{Parser, Subcommand};
use model::backend::BackendKind;
use train::span::{self, StageArgs, StageKind};
use train::vqvae::{self, VqVaeArgs};
use train::world::{self, WorldArgs};

#[derive(Parser)]
#[command(
    name = "train",
    about = "Train span-nav's models; every subcommand keeps the run-directory contract"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Pretrain the occupancy VQ-VAE on a dataset's occupancy samples.
    ///
    /// The run directory gets config.toml, metrics.jsonl, checkpoints/, report.json and
    /// model.safetensors.
    Vqvae {
        #[command(flatten)]
        run: RunCli,
    },
    /// World pretraining: the random VLM of `[vlm] config` learns the dataset's world from its
    /// dense labels (per-patch depth, bird's-eye occupancy, QA, instruction grounding).
    ///
    /// The run directory gets the run contract and the VLM in HF layout (config.json,
    /// model.safetensors, tokenizer.json), which `[vlm] weights` loads.
    VlmPretrain {
        #[command(flatten)]
        run: RunCli,
    },
    /// SPAN-Nav stage I: teacher forcing on ground-truth occupancy latents.
    Stage1 {
        #[command(flatten)]
        run: RunCli,
    },
    /// SPAN-Nav stage II: student forcing on self-predicted latents, from a stage-1 run.
    Stage2 {
        #[command(flatten)]
        run: RunCli,
        /// The stage-1 run directory to start from.
        #[arg(long)]
        from: Option<PathBuf>,
    },
    /// Write a stage run's model as the deployable bundle (config.json, model.safetensors with
    /// HF names, span_nav.json, span_nav.safetensors with the VQ-VAE decoder, tokenizer.json).
    Export {
        /// A finished `train stage1` or `train stage2` run directory.
        #[arg(long)]
        from: PathBuf,
        /// The bundle directory (must not exist).
        #[arg(long)]
        out: PathBuf,
    },
    /// Draw a run's loss curves from its metrics.jsonl, finished or still training: every term
    /// its training records log, with the validation records as dots.
    Plot {
        /// A run directory of any trainer.
        #[arg(long)]
        run: PathBuf,
        /// The value axis: linear, log, or auto (log where a term spans more than two decades).
        #[arg(long, default_value = "auto")]
        scale: train::plot::Scale,
        /// The picture (PNG); by default RUN/loss.png.
        #[arg(long)]
        out: Option<PathBuf>,
    },
}

/// What every training subcommand takes.
#[derive(clap::Args)]
struct RunCli {
    /// Training config (TOML); required unless --resume.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Run directory (the contract of docs/training.md).
    #[arg(long)]
    out: PathBuf,
    /// flex | ndarray | wgpu (wgpu needs `--features wgpu`).
    #[arg(long, default_value = "flex")]
    backend: BackendKind,
    /// Stop after this many optimizer steps in all (the schedule stays that of the full run).
    #[arg(long)]
    max_steps: Option<u64>,
    /// Continue from the latest checkpoint in --out.
    #[arg(long)]
    resume: bool,
}

fn main() -> ExitCode {
    occ_vqvae::allocator::keep_freed_memory();
    match run(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Vqvae { run: RunCli { config, out, backend, max_steps, resume } } => {
            backend.pin_default_device();
            let report = vqvae::run(&VqVaeArgs { config, out: out.clone(), backend, max_steps, resume })?;
            println!(
                "{}: {} steps; val IoU {:.4} continuous, {:.4} quantized; codebook perplexity {:.1}, usage {:.1}%",
                out.display(),
                report.steps,
                report.val_iou,
                report.val_iou_quantized,
                report.codebook_perplexity,
                100.0 * report.codebook_usage
            );
        }
        Command::VlmPretrain { run: RunCli { config, out, backend, max_steps, resume } } => {
            backend.pin_default_device();
            let r = world::run(&WorldArgs { config, out: out.clone(), backend, max_steps, resume })?;
            let optional = |v: Option<f64>| v.map_or("-".to_owned(), |v| format!("{v:.4}"));
            println!(
                "{}: {} steps; val depth {:.4} (constant {:.4}), bird's-eye BCE {} (constant {}), IoU {}, QA {}, \
                 grounding {} (accuracy {}), goal {} (constant {})",
                out.display(),
                r.steps,
                r.val_depth,
                r.val_depth_constant,
                optional(r.val_bev),
                optional(r.val_bev_constant),
                optional(r.val_bev_iou),
                optional(r.val_qa),
                optional(r.val_grounding),
                optional(r.val_grounding_accuracy),
                optional(r.val_goal),
                optional(r.val_goal_constant)
            );
        }
        Command::Stage1 { run } => stage(StageKind::One, run, None)?,
        Command::Stage2 { run, from } => stage(StageKind::Two, run, from)?,
        Command::Export { from, out } => {
            span::export(&from, &out)?;
            println!("{}: bundle of {}", out.display(), from.display());
        }
        Command::Plot { run, scale, out } => {
            let metrics = run.join(train::run_dir::METRICS_FILE);
            let records = train::plot::read_records(&metrics)?;
            let terms = train::plot::logged_terms(&records);
            if terms.is_empty() {
                anyhow::bail!("{}: no training record logs a loss term yet", metrics.display());
            }
            let names: Vec<&str> = terms.iter().map(String::as_str).collect();
            let out = out.unwrap_or_else(|| run.join(train::run_dir::LOSS_PLOT));
            train::plot::loss_curves(&train::plot::run_curves(&records, &names), scale, &out)?;
            println!("{}: {} ({} terms)", out.display(), names.join(", "), names.len());
        }
    }
    Ok(())
}

fn stage(kind: StageKind, cli: RunCli, from: Option<PathBuf>) -> Result<()> {
    cli.backend.pin_default_device();
    let args = StageArgs {
        stage: kind,
        config: cli.config,
        from,
        out: cli.out.clone(),
        backend: cli.backend,
        max_steps: cli.max_steps,
        resume: cli.resume,
    };
    let report = span::run(&args)?;
    let terms: Vec<String> = report
        .last_losses
        .iter()
        .map(|(k, v)| {
            format!("{k} {:.4} (from {:.4})", v, report.first_losses.get(k).copied().unwrap_or(f64::NAN))
        })
        .collect();
    println!(
        "{}: stage {} {} steps; {}; val act {:.4} (reading Enc(O_GT): {}), occupancy IoU {}, latent {} \
         (a constant map: {}); {:.1} samples/s",
        cli.out.display(),
        report.stage,
        report.steps,
        terms.join(", "),
        report.val_act,
        optional(report.val_act_teacher),
        optional(report.val_iou),
        optional(report.val_latent),
        optional(report.val_latent_constant),
        report.samples_per_second
    );
    Ok(())
}

/// `value` to four decimals, `-` when absent.
fn optional(value: Option<f64>) -> String {
    value.map_or("-".to_owned(), |v| format!("{v:.4}"))
}
