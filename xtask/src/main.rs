//! `cargo xtask`: project automation.
//!
//! * `cargo xtask bench [-- CRITERION ARGS]`: runs every criterion benchmark of the workspace in
//!   release mode, then prints one table of medians and throughputs read from criterion's
//!   result files, so benchmark figures can be quoted from one run.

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
}

fn main() -> Result<()> {
    match Cli::parse().command {
        Task::Bench { args } => bench(&args),
    }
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

fn bench(args: &[String]) -> Result<()> {
    let started = std::time::SystemTime::now();
    let status = cargo().args(["bench", "--workspace", "--"]).args(args).status()?;
    if !status.success() {
        bail!("cargo bench failed ({status})");
    }
    let root = target_dir()?.join("criterion");
    let mut rows = Vec::new();
    collect_results(&root, started, &mut rows)?;
    rows.sort();
    println!("\n{:<60} {:>14} {:>20}", "benchmark", "median", "throughput");
    for (id, median, throughput) in rows {
        println!("{id:<60} {median:>14} {throughput:>20}");
    }
    Ok(())
}

/// Finds every `new/benchmark.json` under `dir` written since `since` (this run's results, not
/// stale ones from benchmarks since renamed) and reads it with its `estimates.json`.
fn collect_results(
    dir: &Path,
    since: std::time::SystemTime,
    rows: &mut Vec<(String, String, String)>,
) -> Result<()> {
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

fn read_json(path: &Path) -> Result<Value> {
    let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))
}

fn read_result(benchmark: &Path) -> Result<(String, String, String)> {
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
    Ok((id, format_duration(median_ns), throughput))
}

fn format_duration(ns: f64) -> String {
    match ns {
        ns if ns >= 1e9 => format!("{:.3} s", ns / 1e9),
        ns if ns >= 1e6 => format!("{:.3} ms", ns / 1e6),
        ns if ns >= 1e3 => format!("{:.3} µs", ns / 1e3),
        ns => format!("{ns:.1} ns"),
    }
}
