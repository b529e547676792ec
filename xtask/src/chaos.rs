//! `cargo xtask chaos`: the pipeline killed at random moments. `data generate`, `train vqvae`,
//! `train stage1`, `train stage2` and `eval closed-loop` run at micro sizes twice, in two
//! sandboxes: once straight through, once killed with SIGKILL at seeded random moments (some land
//! inside checkpoint and metric writes) and rerun, with `--resume` where there is one, until each
//! finishes. Then every output of the killed sandbox must equal the straight one's (JSON numbers
//! to 1e-6 relative, other files byte for byte, the export bundle included; timings, checkpoints
//! and `model.bpk` aside), and no temporary (`.partial`) file may be left.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use serde_json::Value;

use crate::{build_release, target_dir};

pub struct ChaosArgs {
    pub seed: u64,
    /// Kills per command.
    pub kills: usize,
    pub out: PathBuf,
}

/// A command of the pipeline, run in a sandbox with relative paths.
struct Step {
    name: &'static str,
    args: Vec<&'static str>,
    /// The output whose presence (and `report.json` in it, for runs) says it finished.
    done: &'static str,
    /// It resumes with `--resume` once its output directory exists.
    resumable: bool,
}

fn steps() -> Vec<Step> {
    let step =
        |name, args: &[&'static str], done, resumable| Step { name, args: args.to_vec(), done, resumable };
    vec![
        step(
            "data generate",
            &["data", "generate", "--config", "data.toml", "--out", "data"],
            "data/manifest.json",
            false,
        ),
        step(
            "train vqvae",
            &["train", "vqvae", "--config", "train.toml", "--out", "vqvae"],
            "vqvae/report.json",
            true,
        ),
        step(
            "train stage1",
            &["train", "stage1", "--config", "train.toml", "--out", "stage1"],
            "stage1/report.json",
            true,
        ),
        step(
            "train stage2",
            &["train", "stage2", "--config", "train.toml", "--from", "stage1", "--out", "stage2"],
            "stage2/report.json",
            true,
        ),
        step(
            "train export",
            &["train", "export", "--from", "stage2", "--out", "bundle"],
            "bundle/span_nav.json",
            false,
        ),
        step(
            "eval closed-loop",
            &[
                "eval",
                "closed-loop",
                "--bundle",
                "bundle",
                "--config",
                "eval.toml",
                "--split",
                "test",
                "--episodes",
                "3",
                "--out",
                "eval",
            ],
            "eval/report.json",
            false,
        ),
    ]
}

/// splitmix64: the kill moments' random numbers.
struct Rng(u64);

impl Rng {
    fn unit(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
    }
}

pub fn chaos(root: &Path, args: &ChaosArgs) -> Result<()> {
    build_release(root, &["data", "train", "eval"])?;
    let bin = target_dir()?.join("release");
    if args.out.exists() {
        std::fs::remove_dir_all(&args.out)
            .with_context(|| format!("{}: cannot remove", args.out.display()))?;
    }
    let (straight, killed) = (args.out.join("straight"), args.out.join("killed"));
    for dir in [&straight, &killed] {
        write_configs(root, dir)?;
    }
    let mut rng = Rng(args.seed);
    let (mut tried, mut landed) = (0, 0);
    for step in steps() {
        let start = Instant::now();
        run_to_end(&bin, &straight, &step, None)?;
        let took = start.elapsed();
        let (t, l) = run_to_end(&bin, &killed, &step, Some((&mut rng, args.kills, took)))?;
        println!(
            "{:<18} {:>6.1} s straight; {t} kills tried, {l} landed before it finished",
            step.name,
            took.as_secs_f64()
        );
        tried += t;
        landed += l;
    }
    let problems = compare_trees(&straight, &killed)?;
    println!("{tried} kills tried, {landed} landed; every command then finished");
    if !problems.is_empty() {
        bail!("the killed pipeline differs from the straight one:\n  {}", problems.join("\n  "));
    }
    println!(
        "every output equals the uninterrupted run's and no temporary file is left ({})",
        args.out.display()
    );
    Ok(())
}

/// The micro pipeline's configs in `dir`: the tiny world cut to 6 scenes, the tiny model with a
/// few steps of each stage and frequent checkpoints, starting from random VLM weights.
fn write_configs(root: &Path, dir: &Path) -> Result<()> {
    std::fs::create_dir_all(dir.join("configs/vlm"))?;
    std::fs::copy(root.join("configs/vlm/tiny.json"), dir.join("configs/vlm/tiny.json"))?;
    let mut data = crate::walk::read_toml(&root.join("configs/data/tiny.toml"))?;
    for (key, value) in [
        ("indoor_scenes", 3),
        ("urban_scenes", 3),
        ("val_scenes", 1),
        ("test_scenes", 1),
        ("episodes_per_scene", 2),
    ] {
        data.insert(key.into(), toml::Value::Integer(value));
    }
    std::fs::write(dir.join("data.toml"), toml::to_string(&data)?)?;
    let mut train = crate::walk::read_toml(&root.join("configs/tiny.toml"))?;
    train.insert("dataset".into(), "data".into());
    let table = |t: &toml::Table, key: &str| -> Result<toml::Table> {
        t.get(key)
            .and_then(|v| v.as_table())
            .cloned()
            .with_context(|| format!("configs/tiny.toml has no [{key}]"))
    };
    let mut vqvae = table(&train, "vqvae")?;
    vqvae.insert("log_every".into(), 2.into());
    vqvae.insert("checkpoint_every".into(), 3.into());
    train.insert("vqvae".into(), vqvae.into());
    let mut vlm = table(&train, "vlm")?;
    vlm.remove("weights");
    train.insert("vlm".into(), vlm.into());
    for (stage, steps) in [("stage1", 10), ("stage2", 6)] {
        let mut s = table(&train, stage)?;
        for (key, value) in [
            ("steps", steps),
            ("batch_size", 4),
            ("qa_batch_size", 2),
            ("log_every", 3),
            ("checkpoint_every", 2),
            ("val_rows", 4),
        ] {
            s.insert(key.into(), toml::Value::Integer(value));
        }
        if stage == "stage1" {
            s.insert("vqvae_from".into(), "vqvae".into());
        }
        train.insert(stage.into(), s.into());
    }
    std::fs::write(dir.join("train.toml"), toml::to_string(&train)?)?;
    let mut eval = crate::walk::read_toml(&root.join("configs/eval/tiny.toml"))?;
    eval.insert("data".into(), "data.toml".into());
    eval.insert("min_step_limit".into(), 4.into());
    eval.insert("step_limit_factor".into(), 0.05.into());
    std::fs::write(dir.join("eval.toml"), toml::to_string(&eval)?)?;
    Ok(())
}

/// Runs `step` in `dir` until it finishes. With `kills`, up to that many runs are killed at a
/// random moment within the straight run's duration first; returns (kills tried, kills that
/// landed before the process ended by itself).
fn run_to_end(
    bin: &Path,
    dir: &Path,
    step: &Step,
    kills: Option<(&mut Rng, usize, Duration)>,
) -> Result<(usize, usize)> {
    let (mut tried, mut landed) = (0, 0);
    let command = |resume: bool| {
        let mut c = Command::new(bin.join(step.args[0]));
        c.current_dir(dir)
            .args(&step.args[1..])
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null());
        if resume && step.resumable {
            c.arg("--resume");
        }
        c
    };
    if let Some((rng, count, took)) = kills {
        for _ in 0..count {
            if dir.join(step.done).exists() {
                break;
            }
            let resume = started(dir, step);
            let mut child =
                command(resume).spawn().with_context(|| format!("{}: cannot start", step.name))?;
            let wait = took.mul_f64(0.05 + 0.9 * rng.unit());
            std::thread::sleep(wait);
            tried += 1;
            if child.try_wait()?.is_none() {
                child.kill()?;
                landed += 1;
            }
            child.wait()?;
        }
    }
    if !dir.join(step.done).exists() {
        let status = command(started(dir, step)).status()?;
        if !status.success() {
            bail!("{} in {} failed ({status}) after {landed} kills", step.name, dir.display());
        }
    }
    Ok((tried, landed))
}

/// Whether a run of `step` has begun in `dir`: its run directory holds `config.toml` (a kill
/// between creating the directory and writing it leaves nothing to resume; a new run accepts
/// that directory).
fn started(dir: &Path, step: &Step) -> bool {
    dir.join(Path::new(step.done).parent().unwrap_or(Path::new(""))).join("config.toml").exists()
}

/// Keys whose values are timings, which differ between any two runs.
fn is_timing(key: &str) -> bool {
    ["per_second", "seconds", "elapsed", "latency", "wall"].iter().any(|t| key.contains(t))
}

/// Every difference between the two sandboxes' outputs, and every temporary file left.
fn compare_trees(straight: &Path, killed: &Path) -> Result<Vec<String>> {
    let mut problems = Vec::new();
    let sandboxes = [straight, killed]
        .map(|p| std::fs::canonicalize(p).unwrap_or_else(|_| p.to_owned()).to_string_lossy().into_owned());
    let (mut a, mut b) = (Vec::new(), Vec::new());
    list_files(straight, straight, &mut a)?;
    list_files(killed, killed, &mut b)?;
    let skipped =
        |p: &Path| p.components().any(|c| c.as_os_str() == "checkpoints") || p.ends_with("model.bpk");
    for path in &b {
        if path.to_string_lossy().contains(".partial") {
            problems.push(format!("{} left behind", path.display()));
        } else if !skipped(path) && !a.contains(path) {
            problems.push(format!("{}: only in the killed run", path.display()));
        }
    }
    for path in a.iter().filter(|p| !skipped(p)) {
        let (x, y) = (straight.join(path), killed.join(path));
        if !y.exists() {
            problems.push(format!("{}: missing", path.display()));
            continue;
        }
        let (bx, mut by) = (std::fs::read(&x)?, std::fs::read(&y)?);
        let name = path.to_string_lossy();
        let equal = if name.ends_with(".json") || name.ends_with(".jsonl") {
            // A path recorded in a run (stage 2's `from.json`) names its own sandbox.
            by = String::from_utf8_lossy(&by).replace(&sandboxes[1], &sandboxes[0]).into_bytes();
            let lines = |bytes: &[u8]| -> Result<Vec<Value>> {
                String::from_utf8_lossy(bytes)
                    .lines()
                    .filter(|l| !l.trim().is_empty())
                    .map(|l| Ok(serde_json::from_str(l)?))
                    .collect()
            };
            let parse = |bytes: &[u8]| -> Result<Vec<Value>> {
                if name.ends_with(".jsonl") { lines(bytes) } else { Ok(vec![serde_json::from_slice(bytes)?]) }
            };
            let (vx, vy) = (parse(&bx)?, parse(&by)?);
            vx.len() == vy.len() && vx.iter().zip(&vy).all(|(p, q)| json_close(p, q, ""))
        } else {
            bx == by
        };
        if !equal {
            problems.push(format!("{}: differs", path.display()));
        }
    }
    Ok(problems)
}

fn list_files(root: &Path, dir: &Path, out: &mut Vec<PathBuf>) -> Result<()> {
    for entry in std::fs::read_dir(dir)? {
        let path = entry?.path();
        if path.is_dir() {
            list_files(root, &path, out)?;
        } else {
            out.push(path.strip_prefix(root)?.to_owned());
        }
    }
    Ok(())
}

/// JSON equality with numbers to 1e-6 relative, timing keys aside.
fn json_close(a: &Value, b: &Value, key: &str) -> bool {
    if is_timing(key) {
        return true;
    }
    match (a, b) {
        (Value::Number(x), Value::Number(y)) => {
            let (x, y) = (x.as_f64().unwrap_or(f64::NAN), y.as_f64().unwrap_or(f64::NAN));
            x == y || (x - y).abs() <= 1e-6 * x.abs().max(y.abs())
        }
        (Value::Array(x), Value::Array(y)) => {
            x.len() == y.len() && x.iter().zip(y).all(|(p, q)| json_close(p, q, key))
        }
        (Value::Object(x), Value::Object(y)) => {
            x.len() == y.len() && x.iter().all(|(k, v)| y.get(k).is_some_and(|w| json_close(v, w, k)))
        }
        _ => a == b,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn json_is_compared_to_a_millionth_with_timings_aside() {
        let a = serde_json::json!({ "loss": 1.0, "samples_per_second": 10.0, "ids": [1, 2] });
        let close = serde_json::json!({ "loss": 1.0000001, "samples_per_second": 99.0, "ids": [1, 2] });
        let far = serde_json::json!({ "loss": 1.001, "samples_per_second": 10.0, "ids": [1, 2] });
        assert!(json_close(&a, &close, ""));
        assert!(!json_close(&a, &far, ""));
        assert!(!json_close(
            &a,
            &serde_json::json!({ "loss": 1.0, "samples_per_second": 10.0, "ids": [1] }),
            ""
        ));
    }
}
