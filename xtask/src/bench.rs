//! `cargo xtask bench`: every criterion benchmark of the workspace, one table of their medians
//! read from criterion's result files, and each benchmarked step with a PyTorch twin as a ratio
//! to it.

use std::path::Path;
use std::process::Command;

use anyhow::{Context, Result, bail};
use serde_json::Value;

use crate::{cargo, read_json, repo_root, target_dir};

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

pub fn bench(args: &[String]) -> Result<()> {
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
