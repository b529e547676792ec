//! `cargo xtask`: project automation.
//!
//! * `cargo xtask bench [-- CRITERION ARGS]`: runs every criterion benchmark of the workspace in
//!   release mode, then prints one table of medians and throughputs read from criterion's
//!   result files, so benchmark figures can be quoted from one run; then times the PyTorch twin
//!   of each training and planning step benchmarked (`scripts/vqvae_reference.py`,
//!   `scripts/stage_reference.py`, `scripts/plan_reference.py`, `scripts/decoder_reference.py`,
//!   run with `$PYTHON` or `python3`)
//!   and prints each backend's step as a ratio to it.
//! * `cargo xtask demo`: the whole walk on the embedded default (`walk`), in release mode, each
//!   step into its usual directory (`data/tiny`, `runs/vqvae`, `runs/vlm`, `runs/stage1`,
//!   `runs/stage2`, `bundle`, `runs/eval-*`), then one summary; resumable, `--fresh` starts over.
//! * `cargo xtask recipe [--config configs/small.toml --eval-config configs/eval/small.toml]`: the
//!   same walk on a larger world, into `runs/<config's name>/`.
//! * `cargo xtask ablate [--config C --eval-config E --out DIR] [--seeds K] [--stage1-steps N]
//!   [--stage2-steps N] [--only NAME,...]`: the paper's ablation variants on a config (see
//!   `ablate`), by default the tiny one after the demo.

mod ablate;
mod bench;
mod chaos;
mod walk;

use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand};
use serde_json::Value;

#[derive(Parser)]
#[command(name = "xtask", about = "span-nav project automation")]
struct Cli {
    #[command(subcommand)]
    command: Task,
}

#[derive(Subcommand)]
enum Task {
    /// Run all criterion benchmarks and print a summary table.
    Bench {
        /// Arguments passed to the benchmarks (a name filter, `--quick`, ...).
        #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
        args: Vec<String>,
    },
    /// The micro pipeline killed with SIGKILL at seeded random moments and rerun (with `--resume`)
    /// until it finishes; its outputs must equal an uninterrupted run's, with no temporary file
    /// left.
    Chaos {
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Kills per command (six commands; export is quick and rarely hit).
        #[arg(long, default_value_t = 4)]
        kills: usize,
        #[arg(long, default_value = "runs/chaos")]
        out: PathBuf,
    },
    /// The deployment server under 1, 4 and 16 concurrent sessions against the in-process
    /// planning step (`crates/serve/benches/load.rs`).
    Loadtest,
    /// Generate the tiny dataset, pretrain the VQ-VAE, train both SPAN-Nav stages, export and
    /// evaluate in the closed loop.
    Demo {
        /// Remove the demo's outputs first instead of reusing them.
        #[arg(long)]
        fresh: bool,
    },
    /// The whole recipe on a larger world, resumable: data, VQ-VAE, world pretraining, both
    /// stages, export, closed loop (SPAN-Nav and the baselines) and open loop; wall time by step
    /// in `<runs>/timings.json`.
    Recipe {
        #[arg(long, default_value = "configs/small.toml")]
        config: String,
        #[arg(long, default_value = "configs/eval/small.toml")]
        eval_config: String,
        /// Where the stages and evaluations go (default `runs/<config's name>`).
        #[arg(long)]
        runs: Option<String>,
        /// Remove the recipe's outputs first instead of reusing them.
        #[arg(long)]
        fresh: bool,
    },
    /// Train and evaluate the paper's ablation variants on a config (the tiny one after the demo).
    Ablate {
        /// The base training config; its `dataset` and `stage1.vqvae_from` must exist.
        #[arg(long, default_value = ablate::DEFAULT_CONFIG)]
        config: String,
        /// The closed-loop benchmark config.
        #[arg(long, default_value = ablate::DEFAULT_EVAL_CONFIG)]
        eval_config: String,
        /// Where the runs and the table go.
        #[arg(long, default_value = ablate::DEFAULT_OUT)]
        out: String,
        #[arg(long, default_value_t = 2)]
        seeds: u64,
        /// Stage-1 steps instead of the tiny config's.
        #[arg(long)]
        stage1_steps: Option<i64>,
        /// Stage-2 steps instead of the tiny config's.
        #[arg(long)]
        stage2_steps: Option<i64>,
        /// Only the variants whose name contains one of these (`--only full,CoT,occupancy`).
        #[arg(long, value_delimiter = ',')]
        only: Vec<String>,
    },
}

/// The repository: the parent of xtask's directory, as cargo gives it to `cargo xtask` when it
/// runs (`env!`'s is where the binary was built, which a target directory shared with another
/// checkout can hand back unchanged).
pub(crate) fn repo_root() -> Result<PathBuf> {
    let dir = std::env::var_os("CARGO_MANIFEST_DIR").context("run xtask as `cargo xtask`")?;
    Ok(PathBuf::from(dir).join(".."))
}

fn main() -> Result<()> {
    match Cli::parse().command {
        Task::Bench { args } => bench::bench(&args),
        Task::Chaos { seed, kills, out } => {
            let root = repo_root()?;
            chaos::chaos(&root, &chaos::ChaosArgs { seed, kills, out: root.join(out) })
        }
        Task::Loadtest => {
            let status = cargo().args(["bench", "--workspace", "--bench", "load"]).status()?;
            anyhow::ensure!(status.success(), "the load bench failed ({status})");
            Ok(())
        }
        Task::Demo { fresh } => walk::Walk {
            train_config: "configs/tiny.toml".into(),
            eval_config: "configs/eval/tiny.toml".into(),
            runs: "runs".into(),
            bundle: "bundle".into(),
            fresh,
        }
        .run(&repo_root()?),
        Task::Recipe { config, eval_config, runs, fresh } => {
            let stem = Path::new(&config).file_stem().and_then(|s| s.to_str()).unwrap_or("recipe").to_owned();
            let runs = runs.unwrap_or_else(|| format!("runs/{stem}"));
            let bundle = format!("{runs}/bundle");
            walk::Walk { train_config: config, eval_config, runs, bundle, fresh }.run(&repo_root()?)
        }
        Task::Ablate { config, eval_config, out, seeds, stage1_steps, stage2_steps, only } => {
            let root = repo_root()?;
            let args =
                ablate::AblateArgs { config, eval_config, out, seeds, stage1_steps, stage2_steps, only };
            ablate::ablate(&root, &args)
        }
    }
}

/// Builds the workspace binaries `packages` (each package's binary has its name) in release
/// mode, in one cargo invocation so that they share one feature resolution.
fn build_release(root: &Path, packages: &[&str]) -> Result<()> {
    let mut command = cargo();
    command.current_dir(root).args(["build", "--release"]);
    for p in packages {
        command.args(["-p", p]);
    }
    let status = command.status()?;
    if !status.success() {
        bail!("building {} failed ({status})", packages.join(", "));
    }
    Ok(())
}

/// Runs the release binary `args[0]` (built by [`build_release`]) with the rest of `args`, in
/// `root`. Running it directly rather than through `cargo run -p` keeps cargo from resolving
/// features for that package alone and rebuilding it.
fn run_binary(root: &Path, args: &[&str]) -> Result<std::process::ExitStatus> {
    let (name, rest) = args.split_first().context("a command line names its binary")?;
    let binary = target_dir()?.join("release").join(name);
    Command::new(&binary)
        .current_dir(root)
        .args(rest)
        .status()
        .with_context(|| format!("{}: cannot run", binary.display()))
}

pub(crate) fn cargo() -> Command {
    Command::new(std::env::var_os("CARGO").unwrap_or_else(|| "cargo".into()))
}

pub(crate) fn target_dir() -> Result<PathBuf> {
    let output = cargo().args(["metadata", "--format-version", "1", "--no-deps"]).output()?;
    if !output.status.success() {
        bail!("cargo metadata failed: {}", String::from_utf8_lossy(&output.stderr));
    }
    let metadata: Value = serde_json::from_slice(&output.stdout).context("parsing cargo metadata")?;
    let dir = metadata["target_directory"].as_str().context("cargo metadata has no target_directory")?;
    Ok(PathBuf::from(dir))
}

/// A JSON file (a run's `report.json`, criterion's results).
pub(crate) fn read_json(path: &Path) -> Result<Value> {
    let text = std::fs::read_to_string(path).with_context(|| format!("{}: cannot read", path.display()))?;
    serde_json::from_str(&text).with_context(|| format!("{}: not JSON", path.display()))
}
