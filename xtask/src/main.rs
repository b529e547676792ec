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
fn repo_root() -> Result<PathBuf> {
    let dir = std::env::var_os("CARGO_MANIFEST_DIR").context("run xtask as `cargo xtask`")?;
    Ok(PathBuf::from(dir).join(".."))
}

fn main() -> Result<()> {
    match Cli::parse().command {
        Task::Bench { args } => bench(&args),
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

fn cargo() -> Command {
    Command::new(std::env::var_os("CARGO").unwrap_or_else(|| "cargo".into()))
}

fn target_dir() -> Result<PathBuf> {
    let output = cargo().args(["metadata", "--format-version", "1", "--no-deps"]).output()?;
    if !output.status.success() {
        bail!("cargo metadata failed: {}", String::from_utf8_lossy(&output.stderr));
    }
    let metadata: Value = serde_json::from_slice(&output.stdout).context("parsing cargo metadata")?;
    let dir = metadata["target_directory"].as_str().context("cargo metadata has no target_directory")?;
    Ok(PathBuf::from(dir))
}

/// One benchmark's result: its id, the median in nanoseconds, the throughput as text.
struct BenchResult {
    id: String,
    median_ns: f64,
    throughput: String,
}

/// A benchmarked step with a PyTorch twin: criterion ids `{prefix}{backend}`, and the script
/// (with its arguments) that times the same step in PyTorch and prints a JSON line with
/// `median_ms_per_step`.
struct Twin {
    what: String,
    prefix: String,
    script: &'static str,
    args: Vec<String>,
}

/// The VQ-VAE step (`vqvae_step` bench), the decoder's prefill and decoding step
/// (`qwen3vl_decoder`), the planning step (`span_nav_plan`, each model and token count) and the
/// stage steps (`stage_step`, each model and stage).
fn twins() -> Vec<Twin> {
    let mut twins = vec![Twin {
        what: "VQ-VAE step".into(),
        prefix: "vqvae/train_step_batch8_".into(),
        script: "scripts/vqvae_reference.py",
        args: vec!["bench".into()],
    }];
    for (what, bench) in [("prefill", "prefill_256_"), ("decode", "decode_step_after_256_")] {
        twins.push(Twin {
            what: format!("decoder {what} (2B layers)"),
            prefix: format!("qwen3vl_decoder_2b_2layers/{bench}"),
            script: "scripts/decoder_reference.py",
            args: ["--what", what].map(String::from).into(),
        });
    }
    for model in ["tiny", "2b_2layers"] {
        for tokens in ["1", "150"] {
            twins.push(Twin {
                what: format!("planning step ({model}, N = {tokens})"),
                prefix: format!("span_nav_plan_step/{model}_n{tokens}_"),
                script: "scripts/plan_reference.py",
                args: ["--model", model, "--tokens", tokens].map(String::from).into(),
            });
        }
    }
    for model in ["tiny", "2b_2layer"] {
        for stage in ["1", "2"] {
            twins.push(Twin {
                what: format!("stage-{stage} step ({model})"),
                prefix: format!("stage/train_step{stage}_{model}_"),
                script: "scripts/stage_reference.py",
                args: ["bench", "--model", model, "--stage", stage].map(String::from).into(),
            });
        }
    }
    twins
}

fn bench(args: &[String]) -> Result<()> {
    let started = std::time::SystemTime::now();
    let status = cargo().args(["bench", "--workspace", "--"]).args(args).status()?;
    if !status.success() {
        bail!("cargo bench failed ({status})");
    }
    let mut rows = Vec::new();
    collect_results(&target_dir()?.join("criterion"), started, &mut rows)?;
    rows.sort_by(|a, b| a.id.cmp(&b.id));
    println!("\n{:<60} {:>14} {:>20}", "benchmark", "median", "throughput");
    for row in &rows {
        println!("{:<60} {:>14} {:>20}", row.id, format_duration(row.median_ns), row.throughput);
    }
    for twin in twins() {
        let steps: Vec<&BenchResult> = rows.iter().filter(|row| row.id.starts_with(&twin.prefix)).collect();
        if !steps.is_empty() {
            compare_with_pytorch(&twin, &steps)?;
        }
    }
    Ok(())
}

/// Times `twin`'s step in PyTorch (right after the Rust benchmarks, with `$PYTHON` or `python3`)
/// and prints each backend's step as a ratio to it; says why and skips it where Python or torch
/// is missing.
fn compare_with_pytorch(twin: &Twin, steps: &[&BenchResult]) -> Result<()> {
    let python = std::env::var("PYTHON").unwrap_or_else(|_| "python3".into());
    let script = repo_root()?.join(twin.script);
    println!("\nthe same {} in PyTorch ({python} {} {}):", twin.what, twin.script, twin.args.join(" "));
    let output = match Command::new(&python).arg(&script).args(&twin.args).output() {
        Ok(output) => output,
        Err(e) => {
            println!("  skipped: {python} cannot run ({e})");
            return Ok(());
        }
    };
    if !output.status.success() {
        let stderr = String::from_utf8_lossy(&output.stderr);
        println!("  skipped: {}", stderr.lines().last().unwrap_or("the script failed"));
        return Ok(());
    }
    let stdout = String::from_utf8_lossy(&output.stdout);
    let name = twin.script;
    let line = stdout.lines().last().with_context(|| format!("{name} printed nothing"))?;
    let report: Value = serde_json::from_str(line).with_context(|| format!("{name}: not JSON: {line}"))?;
    let pytorch_ms =
        report["median_ms_per_step"].as_f64().with_context(|| format!("{name}: no median_ms_per_step"))?;
    println!("  pytorch {}: {}", report["torch"].as_str().unwrap_or("?"), format_duration(pytorch_ms * 1e6));
    for step in steps {
        let backend = &step.id[twin.prefix.len()..];
        println!("  {backend}: {:.2}× PyTorch's step", step.median_ns / (pytorch_ms * 1e6));
    }
    Ok(())
}

/// Finds every `new/benchmark.json` under `dir` written since `since` (this run's results, not
/// stale ones from benchmarks since renamed) and reads it with its `estimates.json`.
fn collect_results(dir: &Path, since: std::time::SystemTime, rows: &mut Vec<BenchResult>) -> Result<()> {
    let Ok(entries) = std::fs::read_dir(dir) else { return Ok(()) };
    for entry in entries {
        let path = entry?.path();
        if path.is_dir() {
            collect_results(&path, since, rows)?;
        } else if path.file_name().is_some_and(|n| n == "benchmark.json")
            && path.parent().is_some_and(|p| p.ends_with("new"))
            && std::fs::metadata(&path)?.modified()? >= since
        {
            rows.push(read_result(&path)?);
        }
    }
    Ok(())
}

/// A JSON file (a run's `report.json`, criterion's results).
fn read_json(path: &Path) -> Result<Value> {
    let text = std::fs::read_to_string(path).with_context(|| format!("{}: cannot read", path.display()))?;
    serde_json::from_str(&text).with_context(|| format!("{}: not JSON", path.display()))
}

fn read_result(benchmark: &Path) -> Result<BenchResult> {
    let meta = read_json(benchmark)?;
    let estimates = read_json(&benchmark.with_file_name("estimates.json"))?;
    let id = meta["full_id"].as_str().unwrap_or("?").to_owned();
    let median_ns = estimates["median"]["point_estimate"].as_f64().context("estimates.json has no median")?;
    let per_second = |n: f64| n / (median_ns * 1e-9);
    let throughput = match &meta["throughput"] {
        Value::Object(t) => match (t.get("Elements"), t.get("Bytes")) {
            (Some(n), _) => format!("{:.0} elem/s", per_second(n.as_f64().unwrap_or(0.0))),
            (_, Some(n)) => format!("{:.1} MB/s", per_second(n.as_f64().unwrap_or(0.0)) / 1e6),
            _ => String::new(),
        },
        _ => String::new(),
    };
    Ok(BenchResult { id, median_ns, throughput })
}

fn format_duration(ns: f64) -> String {
    match ns {
        ns if ns >= 1e9 => format!("{:.3} s", ns / 1e9),
        ns if ns >= 1e6 => format!("{:.3} ms", ns / 1e6),
        ns if ns >= 1e3 => format!("{:.3} µs", ns / 1e3),
        ns => format!("{ns:.1} ns"),
    }
}
