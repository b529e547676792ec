//! The walk a new user takes, as one resumable command: `cargo xtask demo` on the embedded default
//! (`configs/tiny.toml`) and `cargo xtask recipe --config C --eval-config E` on a larger world
//! (`configs/small.toml`). Its steps follow from the two configs: `data generate` (the eval
//! config's data config into the training config's `dataset`), `train vqvae` (into
//! `stage1.vqvae_from`), `train vlm-pretrain` (into `vlm.weights`, where the training config's
//! stages start from a world-pretrained VLM: `vlm.weights` and a `[vlm_pretrain]` table),
//! `train stage1`, `train stage2`, `train export`, `eval closed-loop` on the test split (SPAN-Nav,
//! then the privileged A*+VO planner, the fair go-straight and the go-straight oracle), and
//! `eval open-loop` on the validation split. Then one summary, and each step's wall time in
//! `<runs>/timings.json`.
//!
//! **Resuming.** A step whose output is complete is skipped: a dataset or a bundle (their
//! writers create them atomically), a training run with its `report.json`, an open-loop report.
//! A training run stopped after a checkpoint continues with `--resume`; one stopped before its
//! first is started again. The closed loops always run; each skips the episodes it has records
//! of. `--fresh` removes every output first.

use std::path::Path;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use serde_json::{Value, json};
use toml::Table;

use crate::{build_release, read_json, run_binary};

/// Where a walk reads its configs and writes its runs.
pub struct Walk {
    pub train_config: String,
    pub eval_config: String,
    /// The stages, evaluations and `timings.json` go under it.
    pub runs: String,
    pub bundle: String,
    /// Remove every output first.
    pub fresh: bool,
}

/// How a step's output tells that it is done.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Output {
    /// A directory written atomically: done when it exists (`marker` inside, when given).
    Atomic(Option<&'static str>),
    /// A training run directory (`train_stage`).
    TrainRun,
    /// A closed-loop run: always run, resuming its records.
    ClosedLoop,
    /// A file: done when it exists.
    File,
}

/// One step: its name, its output and the command line that writes it (without `--out` for
/// training runs, which [`train_stage`] adds).
struct Step {
    name: String,
    output: String,
    kind: Output,
    args: Vec<String>,
}

/// What the training and eval configs name.
#[derive(Debug, PartialEq, Eq)]
struct Inputs {
    data_config: String,
    dataset: String,
    vqvae: String,
    /// The world-pretrained VLM the stages start from.
    vlm: Option<String>,
}

pub(crate) fn read_toml(path: &Path) -> Result<Table> {
    std::fs::read_to_string(path)
        .with_context(|| format!("{}: cannot read", path.display()))?
        .parse()
        .with_context(|| format!("{}: not TOML", path.display()))
}

fn inputs(train: &Table, train_path: &str, eval: &Table, eval_path: &str) -> Result<Inputs> {
    let text = |t: &Table, key: &str| t.get(key).and_then(toml::Value::as_str).map(str::to_owned);
    let nested = |t: &Table, table: &str, key: &str| {
        t.get(table).and_then(|s| s.as_table()).and_then(|s| text(s, key))
    };
    let dataset = text(train, "dataset").with_context(|| format!("{train_path}: expected `dataset`"))?;
    let data_config =
        text(eval, "data").with_context(|| format!("{eval_path}: expected `data`, the data config"))?;
    // `stage1.vqvae_from`'s default (`train::config::StageRun::stage1`).
    let vqvae = nested(train, "stage1", "vqvae_from").unwrap_or_else(|| "runs/vqvae".to_owned());
    let vlm = nested(train, "vlm", "weights").filter(|_| train.contains_key("vlm_pretrain"));
    Ok(Inputs { data_config, dataset, vqvae, vlm })
}

impl Walk {
    fn steps(&self, i: &Inputs) -> Vec<Step> {
        let run = |p: &str| format!("{}/{p}", self.runs);
        let (config, eval) = (self.train_config.as_str(), self.eval_config.as_str());
        let step = |name: &str, output: String, kind: Output, args: &[&str]| Step {
            name: name.to_owned(),
            output,
            kind,
            args: args.iter().map(|a| (*a).to_owned()).collect(),
        };
        let (stage1, stage2) = (run("stage1"), run("stage2"));
        let mut steps = vec![
            step(
                "data generate",
                i.dataset.clone(),
                Output::Atomic(None),
                &["data", "generate", "--config", &i.data_config, "--out", &i.dataset],
            ),
            step("train vqvae", i.vqvae.clone(), Output::TrainRun, &["train", "vqvae", "--config", config]),
        ];
        if let Some(vlm) = &i.vlm {
            steps.push(step(
                "train vlm-pretrain",
                vlm.clone(),
                Output::TrainRun,
                &["train", "vlm-pretrain", "--config", config],
            ));
        }
        steps.extend([
            step("train stage1", stage1.clone(), Output::TrainRun, &["train", "stage1", "--config", config]),
            step(
                "train stage2",
                stage2.clone(),
                Output::TrainRun,
                &["train", "stage2", "--config", config, "--from", &stage1],
            ),
            step(
                "train export",
                self.bundle.clone(),
                Output::Atomic(Some("span_nav.json")),
                &["train", "export", "--from", &stage2, "--out", &self.bundle],
            ),
        ]);
        let closed_loop = |name: &str, out: String, policy: &[&str]| {
            let mut args = vec!["eval", "closed-loop"];
            args.extend(policy);
            args.extend(["--split", "test", "--config", eval, "--out", &out]);
            step(name, out.clone(), Output::ClosedLoop, &args)
        };
        let open = run("eval-open-loop.json");
        steps.extend([
            closed_loop("eval span-nav", run("eval-span-nav"), &["--bundle", &self.bundle]),
            step(
                "eval open loop",
                open.clone(),
                Output::File,
                &[
                    "eval",
                    "open-loop",
                    "--bundle",
                    &self.bundle,
                    "--dataset",
                    &i.dataset,
                    "--split",
                    "val",
                    "--out",
                    &open,
                ],
            ),
            closed_loop("eval privileged", run("eval-privileged"), &["--policy", "privileged"]),
            closed_loop("eval straight", run("eval-straight"), &["--policy", "straight"]),
            closed_loop("eval oracle", run("eval-straight-oracle"), &["--policy", "straight-oracle"]),
        ]);
        steps
    }

    /// Runs the walk in `root`; prints the summary.
    pub fn run(&self, root: &Path) -> Result<()> {
        let train = read_toml(&root.join(&self.train_config))?;
        let eval = read_toml(&root.join(&self.eval_config))?;
        let inputs = inputs(&train, &self.train_config, &eval, &self.eval_config)?;
        let steps = self.steps(&inputs);
        build_release(root, &["data", "train", "eval"])?;
        let mut timings = Vec::new();
        for step in &steps {
            let output = root.join(&step.output);
            if self.fresh && output.exists() {
                if output.is_dir() {
                    std::fs::remove_dir_all(&output)
                } else {
                    std::fs::remove_file(&output)
                }
                .with_context(|| format!("{}: cannot remove", output.display()))?;
            }
            let started = Instant::now();
            let args: Vec<&str> = step.args.iter().map(String::as_str).collect();
            let ran = match step.kind {
                Output::Atomic(marker) if marker.map_or(output.exists(), |m| output.join(m).exists()) => {
                    false
                }
                Output::File if output.exists() => false,
                Output::TrainRun => train_stage(root, &step.name, &args, &step.output)?,
                _ => {
                    run(root, &step.name, &args)?;
                    true
                }
            };
            if !ran {
                println!("== {}: {} exists, skipped (--fresh reruns it)", step.name, step.output);
            }
            timings.push((step.name.clone(), ran.then(|| started.elapsed().as_secs_f64())));
        }
        let times: Vec<Value> = timings.iter().map(|(n, s)| json!({"step": n, "seconds": s})).collect();
        let total: f64 = timings.iter().filter_map(|t| t.1).sum();
        let path = root.join(&self.runs).join("timings.json");
        std::fs::create_dir_all(root.join(&self.runs))?;
        std::fs::write(
            &path,
            serde_json::to_string_pretty(&json!({"steps": times, "total_seconds": total}))?,
        )
        .with_context(|| format!("{}: cannot write", path.display()))?;
        self.summary(root, &inputs, &timings)
    }

    fn summary(&self, root: &Path, inputs: &Inputs, timings: &[(String, Option<f64>)]) -> Result<()> {
        println!("\n== summary");
        for (name, seconds) in timings {
            match seconds {
                Some(s) => println!("{name:<20} {s:>8.1} s"),
                None => println!("{name:<20}  (reused)"),
            }
        }
        let report = |dir: &str| read_json(&root.join(dir).join("report.json"));
        let number = |v: &Value| v.as_f64().map_or("-".to_owned(), |v| format!("{v:.4}"));
        let vq = report(&inputs.vqvae)?;
        println!(
            "vqvae:  val IoU {} continuous, {} quantized",
            number(&vq["val_iou"]),
            number(&vq["val_iou_quantized"])
        );
        if let Some(vlm) = &inputs.vlm {
            let r = report(vlm)?;
            println!(
                "vlm-pretrain: val depth {} (constant {}), bird's-eye BCE {} (constant {}), QA {}, grounding accuracy {}, \
                 goal {} (constant {})",
                number(&r["val_depth"]),
                number(&r["val_depth_constant"]),
                number(&r["val_bev"]),
                number(&r["val_bev_constant"]),
                number(&r["val_qa"]),
                number(&r["val_grounding_accuracy"]),
                number(&r["val_goal"]),
                number(&r["val_goal_constant"])
            );
        }
        for stage in ["stage1", "stage2"] {
            let dir = format!("{}/{stage}", self.runs);
            let r = report(&dir)?;
            let terms: Vec<String> = r["last_losses"]
                .as_object()
                .map(|m| {
                    m.iter()
                        .map(|(k, v)| format!("{k} {} (from {})", number(v), number(&r["first_losses"][k])))
                        .collect()
                })
                .unwrap_or_default();
            println!(
                "{dir}: {}; val act {} (reading Enc(O_GT): {}), occupancy IoU {}",
                terms.join(", "),
                number(&r["val_act"]),
                number(&r["val_act_teacher"]),
                number(&r["val_iou"])
            );
        }
        println!("bundle: {}", root.join(&self.bundle).display());
        let open = &read_json(&root.join(format!("{}/eval-open-loop.json", self.runs)))?["all"];
        println!(
            "\nopen loop on the validation split: L_act {} over {} steps (the mean trajectory, which ignores the inputs: {})",
            number(&open["l_act"]),
            open["steps"].as_u64().unwrap_or(0),
            number(&open["l_act_mean_trajectory"])
        );
        println!(
            "\nclosed loop on the test split (held-out scenes; go straight is told what the model is told, \
             the oracle VLN's goal too):"
        );
        let columns = ["sr", "spl", "ne", "os", "ndtw", "cost", "occupancy_iou"];
        println!("{:<18} {:>8} {}", "policy", "episodes", columns.map(|c| format!("{c:>7}")).join(" "));
        for (name, dir) in [
            ("SPAN-Nav", "eval-span-nav"),
            ("privileged A*+VO", "eval-privileged"),
            ("go straight", "eval-straight"),
            ("oracle straight", "eval-straight-oracle"),
        ] {
            let all = &report(&format!("{}/{dir}", self.runs))?["all"];
            let cells: Vec<String> = columns
                .iter()
                .map(|c| all[*c].as_f64().map_or(format!("{:>7}", "-"), |v| format!("{v:>7.3}")))
                .collect();
            println!("{name:<18} {:>8} {}", all["episodes"].as_u64().unwrap_or(0), cells.join(" "));
        }
        Ok(())
    }
}

pub fn run(root: &Path, step: &str, args: &[&str]) -> Result<()> {
    println!("== {step}");
    let status = run_binary(root, args)?;
    if !status.success() {
        bail!("{step} failed ({status})");
    }
    Ok(())
}

/// What a stage's run directory asks for.
#[derive(Debug, PartialEq, Eq)]
enum StageState {
    /// Finished (`report.json`).
    Done,
    /// Stopped after a checkpoint: `--resume` continues it exactly.
    Resume,
    /// Absent, or stopped before its first checkpoint (removed and started again).
    Fresh,
}

fn stage_state(out: &Path) -> StageState {
    // A complete checkpoint is `checkpoints/step-<digits>` (`train::checkpoint`); staging
    // directories of interrupted saves carry a suffix.
    let complete = |name: &str| {
        name.strip_prefix("step-").is_some_and(|d| !d.is_empty() && d.bytes().all(|b| b.is_ascii_digit()))
    };
    let has_checkpoint = std::fs::read_dir(out.join("checkpoints"))
        .is_ok_and(|entries| entries.flatten().any(|e| complete(&e.file_name().to_string_lossy())));
    match (out.join("report.json").exists(), has_checkpoint) {
        (true, _) => StageState::Done,
        (false, true) => StageState::Resume,
        (false, false) => StageState::Fresh,
    }
}

/// Runs the training command `args` into `out` unless it finished there, resuming a run that was
/// stopped (a killed `ablate`) from its last checkpoint.
/// Whether it ran.
pub fn train_stage(root: &Path, step: &str, args: &[&str], out: &str) -> Result<bool> {
    let dir = root.join(out);
    match stage_state(&dir) {
        StageState::Done => return Ok(false),
        StageState::Resume => {
            run(root, &format!("{step} (resumed)"), &[args, &["--resume", "--out", out]].concat())?
        }
        StageState::Fresh => {
            if dir.exists() {
                std::fs::remove_dir_all(&dir).with_context(|| format!("{out}: cannot remove"))?;
            }
            run(root, step, &[args, &["--out", out]].concat())?
        }
    }
    Ok(true)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Table {
        text.parse().unwrap()
    }

    #[test]
    fn the_steps_follow_from_the_configs() {
        let train = parse(
            "dataset = \"data/small\"\n[stage1]\nvqvae_from = \"runs/small/vqvae\"\n[vlm]\nweights = \"runs/small/vlm\"\n[vlm_pretrain]\nsteps = 3\n",
        );
        let eval = parse("data = \"configs/data/small.toml\"\n");
        let i = inputs(&train, "t.toml", &eval, "e.toml").unwrap();
        assert_eq!(
            i,
            Inputs {
                data_config: "configs/data/small.toml".into(),
                dataset: "data/small".into(),
                vqvae: "runs/small/vqvae".into(),
                vlm: Some("runs/small/vlm".into()),
            }
        );
        let walk = Walk {
            train_config: "t.toml".into(),
            eval_config: "e.toml".into(),
            runs: "runs/small".into(),
            bundle: "runs/small/bundle".into(),
            fresh: false,
        };
        let names: Vec<String> =
            walk.steps(&i).iter().map(|s| format!("{} -> {}", s.name, s.output)).collect();
        assert_eq!(
            names,
            [
                "data generate -> data/small",
                "train vqvae -> runs/small/vqvae",
                "train vlm-pretrain -> runs/small/vlm",
                "train stage1 -> runs/small/stage1",
                "train stage2 -> runs/small/stage2",
                "train export -> runs/small/bundle",
                "eval span-nav -> runs/small/eval-span-nav",
                "eval open loop -> runs/small/eval-open-loop.json",
                "eval privileged -> runs/small/eval-privileged",
                "eval straight -> runs/small/eval-straight",
                "eval oracle -> runs/small/eval-straight-oracle",
            ]
        );
        // Without `[vlm_pretrain]` (a real checkpoint in `vlm.weights`) or without weights, no
        // world pretraining; `vqvae_from` has the trainer's default.
        let real = parse("dataset = \"d\"\n[vlm]\nweights = \"Qwen3-VL-2B\"\n");
        assert_eq!(inputs(&real, "t", &eval, "e").unwrap().vlm, None);
        let random = parse("dataset = \"d\"\n[vlm_pretrain]\nsteps = 3\n");
        let i = inputs(&random, "t", &eval, "e").unwrap();
        assert_eq!((i.vlm, i.vqvae.as_str()), (None, "runs/vqvae"));
        let e = inputs(&random, "t", &parse(""), "e.toml").unwrap_err().to_string();
        assert!(e.contains("e.toml") && e.contains("`data`"), "{e}");
    }

    #[test]
    fn a_stopped_stage_resumes_after_a_checkpoint_and_restarts_before_one() {
        let tmp = std::env::temp_dir().join(format!("walk-stage-state-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&tmp);
        assert_eq!(stage_state(&tmp), StageState::Fresh);
        std::fs::create_dir_all(tmp.join("checkpoints/step-00000050.partial")).unwrap();
        std::fs::write(tmp.join("config.toml"), "").unwrap();
        assert_eq!(stage_state(&tmp), StageState::Fresh, "an unfinished save is no checkpoint");
        std::fs::create_dir_all(tmp.join("checkpoints/step-00000050")).unwrap();
        assert_eq!(stage_state(&tmp), StageState::Resume);
        std::fs::write(tmp.join("report.json"), "{}").unwrap();
        assert_eq!(stage_state(&tmp), StageState::Done);
        std::fs::remove_dir_all(&tmp).unwrap();
    }
}
