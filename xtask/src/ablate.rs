//! `cargo xtask ablate`: the paper's ablations on a base config (`configs/tiny.toml` by default,
//! `--config configs/small.toml --eval-config configs/eval/small.toml` for the small world).
//! Each variant is the base config with one change, trained (stage 1, stage 2 unless the variant
//! skips it), exported and evaluated in the closed loop on the test split and open loop on the
//! validation split, once per seed; the table gives the mean and the spread (sample standard
//! deviation) over seeds of the occupancy IoU, SR, SPL, NE and the open-loop `L_act`, with the
//! privileged planner's, the fair go-straight's (told what the model is told) and the go-straight
//! oracle's (told VLN's goal too) rows and the open-loop score of the mean trajectory for
//! reference.
//!
//! Everything goes under `<out>/<variant>/seed-<k>/` (`--out`, by default `runs/ablate`:
//! `config.toml`, `stage1`, `stage2`, `bundle`, `eval`, `open-loop.json`), reused when present
//! (a killed stage resumes from its last checkpoint; w/o stage II uses the full model's stage 1
//! when both run: their configs are the same; the closed loop always runs, resuming its records,
//! so a test split grown since is evaluated in full), the baselines under
//! `<out>/{privileged,straight,straight-oracle}`,
//! and the table into `<out>/table.md` and `table.json`. The data and the VQ-VAE are the base
//! config's `dataset` and `stage1.vqvae_from` (for the tiny config the demo's `data/tiny` and
//! `runs/vqvae`).

use std::collections::HashMap;
use std::path::Path;

use anyhow::{Context, Result, bail};
use serde_json::{Value, json};
use toml::Table;

use crate::walk::{run, train_stage};
use crate::{build_release, read_json};

/// A variant: its name and its changes to the tiny config, as (table path, key, value).
struct Variant {
    name: &'static str,
    changes: Vec<(&'static str, &'static str, toml::Value)>,
    stage2: bool,
}

fn variants() -> Vec<Variant> {
    let set = |table, key, value: toml::Value| (table, key, value);
    vec![
        Variant { name: "full", changes: vec![], stage2: true },
        Variant {
            name: "discrete token",
            changes: vec![set("span_nav", "spatial", "discrete".into())],
            stage2: true,
        },
        Variant {
            name: "w/o occupancy",
            changes: vec![set("span_nav", "occupancy", false.into())],
            stage2: true,
        },
        Variant { name: "w/o CoT", changes: vec![set("span_nav", "cot", false.into())], stage2: true },
        Variant { name: "w/o ED init", changes: vec![set("stage1", "ed_init", false.into())], stage2: true },
        Variant { name: "w/o stage II", changes: vec![], stage2: false },
        Variant {
            name: "N = 4 tokens",
            changes: vec![set("span_nav", "spatial_tokens", 4.into())],
            stage2: true,
        },
        Variant {
            name: "N = 16 tokens",
            changes: vec![set("span_nav", "spatial_tokens", 16.into())],
            stage2: true,
        },
    ]
}

/// Options of `cargo xtask ablate`.
pub struct AblateArgs {
    /// The base training config (its `dataset` and `stage1.vqvae_from` must exist).
    pub config: String,
    /// The closed-loop benchmark (`eval closed-loop --config`).
    pub eval_config: String,
    /// Where the variants' runs and the table go.
    pub out: String,
    pub seeds: u64,
    /// Stage step counts instead of the tiny config's (quicker, rougher tables).
    pub stage1_steps: Option<i64>,
    pub stage2_steps: Option<i64>,
    /// Only the variants whose name contains one of these (all when empty).
    pub only: Vec<String>,
}

/// `--config`, `--eval-config` and `--out` by default: the tiny config after the demo.
pub const DEFAULT_CONFIG: &str = "configs/tiny.toml";
pub const DEFAULT_EVAL_CONFIG: &str = "configs/eval/tiny.toml";
pub const DEFAULT_OUT: &str = "runs/ablate";

impl Default for AblateArgs {
    /// The tiny config after the demo, two seeds, its step counts, every variant.
    fn default() -> Self {
        Self {
            config: DEFAULT_CONFIG.into(),
            eval_config: DEFAULT_EVAL_CONFIG.into(),
            out: DEFAULT_OUT.into(),
            seeds: 2,
            stage1_steps: None,
            stage2_steps: None,
            only: Vec::new(),
        }
    }
}

fn dir_name(name: &str) -> String {
    name.chars().map(|c| if c.is_ascii_alphanumeric() { c.to_ascii_lowercase() } else { '-' }).collect()
}

/// The tiny config with `variant`'s changes, `seed` and the step counts.
fn variant_config(base: &Table, variant: &Variant, seed: u64, args: &AblateArgs) -> Result<String> {
    let mut config = base.clone();
    config.insert("seed".into(), toml::Value::Integer(seed as i64));
    let mut changes = variant.changes.clone();
    if let Some(steps) = args.stage1_steps {
        changes.push(("stage1", "steps", steps.into()));
    }
    if let Some(steps) = args.stage2_steps {
        changes.push(("stage2", "steps", steps.into()));
    }
    for (table, key, value) in changes {
        let mut at = &mut config;
        for part in table.split('.') {
            at = at
                .get_mut(part)
                .and_then(toml::Value::as_table_mut)
                .with_context(|| format!("{} has no [{table}] table", args.config))?;
        }
        at.insert(key.into(), value);
    }
    Ok(toml::to_string(&config)?)
}

/// The table's columns, in order: (key in a seed's scores, heading).
const COLUMNS: [(&str, &str); 5] = [
    ("occupancy_iou", "occupancy IoU"),
    ("sr", "SR"),
    ("spl", "SPL"),
    ("ne", "NE (m)"),
    ("open_loop_l_act", "open-loop L_act"),
];

/// A row of the table: per column the mean and spread over seeds, `None` where no seed has it.
struct Row {
    name: &'static str,
    cells: Vec<Option<(f64, f64)>>,
}

impl Row {
    fn over_seeds(name: &'static str, per_seed: &[Value]) -> Self {
        let cells = COLUMNS
            .iter()
            .map(|(key, _)| {
                let values: Vec<f64> = per_seed.iter().filter_map(|r| r[key].as_f64()).collect();
                (!values.is_empty()).then(|| mean_spread(&values))
            })
            .collect();
        Self { name, cells }
    }

    fn markdown(&self) -> String {
        let cell = |c: &Option<(f64, f64)>| c.map_or("-".to_owned(), |(m, s)| format!("{m:.3} ± {s:.3}"));
        format!("| {} | {} |\n", self.name, self.cells.iter().map(cell).collect::<Vec<_>>().join(" | "))
    }

    fn json(&self) -> Value {
        let mut row = json!({"variant": self.name});
        for ((key, _), c) in COLUMNS.iter().zip(&self.cells) {
            row[*key] = c.map_or(Value::Null, |(m, s)| json!({"mean": m, "std": s}));
        }
        row
    }
}

/// Mean and sample standard deviation (0 for one value).
fn mean_spread(values: &[f64]) -> (f64, f64) {
    let n = values.len() as f64;
    let mean = values.iter().sum::<f64>() / n;
    let var = if values.len() > 1 {
        values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0)
    } else {
        0.0
    };
    (mean, var.sqrt())
}

/// `eval closed-loop` on the benchmark `eval_config`'s test split into `out`; `policy` selects
/// the policy (`--bundle DIR` or `--policy NAME`).
fn closed_loop(root: &Path, step: &str, policy: &[&str], eval_config: &str, out: &str) -> Result<()> {
    let split = ["--split", "test", "--config", eval_config, "--out", out];
    run(root, step, &[&["eval", "closed-loop"], policy, &split].concat())
}

/// The base config's dataset and VQ-VAE run, which every variant reuses.
fn base_inputs<'a>(base: &'a Table, config: &str) -> Result<(&'a str, &'a str)> {
    let dataset = base.get("dataset").and_then(toml::Value::as_str);
    let vqvae = base.get("stage1").and_then(|s| s.get("vqvae_from")).and_then(toml::Value::as_str);
    match (dataset, vqvae) {
        (Some(d), Some(v)) => Ok((d, v)),
        _ => bail!("{config}: expected `dataset` and `stage1.vqvae_from` (paths)"),
    }
}

pub fn ablate(root: &Path, args: &AblateArgs) -> Result<()> {
    let base_path = root.join(&args.config);
    let base: Table = std::fs::read_to_string(&base_path)
        .with_context(|| format!("{}: cannot read", base_path.display()))?
        .parse()
        .with_context(|| format!("{}: not TOML", base_path.display()))?;
    let (dataset, vqvae) = base_inputs(&base, &args.config)?;
    let vlm = base.get("vlm").and_then(|v| v.get("weights")).and_then(toml::Value::as_str);
    for (needed, step) in [(dataset, "data generate"), (vqvae, "train vqvae")]
        .into_iter()
        .chain(vlm.map(|v| (v, "train vlm-pretrain")))
    {
        if !root.join(needed).exists() {
            bail!(
                "{needed} (from {}) is missing: run its {step} first (`cargo xtask demo` for the tiny config)",
                args.config
            );
        }
    }
    // The demo's set, so that the demo's build is reused.
    build_release(root, &["data", "train", "eval"])?;
    let out = root.join(&args.out);
    let (mut rows, mut mean_trajectory) = (Vec::new(), None);
    let mut stage1_runs: HashMap<String, String> = HashMap::new();
    for variant in variants()
        .iter()
        .filter(|v| args.only.is_empty() || args.only.iter().any(|o| v.name.contains(o.as_str())))
    {
        let mut per_seed = Vec::new();
        for seed in 0..args.seeds {
            let dir = out.join(dir_name(variant.name)).join(format!("seed-{seed}"));
            std::fs::create_dir_all(&dir)?;
            let rel = |p: &str| dir.join(p).to_string_lossy().into_owned();
            let config = rel("config.toml");
            let text = variant_config(&base, variant, seed, args)?;
            std::fs::write(&config, &text)?;
            let tag = format!("{} seed {seed}", variant.name);
            // A variant whose config equals an earlier one's (w/o stage II and full) shares its stage 1.
            let s1 = stage1_runs.get(&text).cloned().unwrap_or_else(|| rel("stage1"));
            let (s2, bundle, eval) = (rel("stage2"), rel("bundle"), rel("eval"));
            train_stage(root, &format!("{tag}: stage1"), &["train", "stage1", "--config", &config], &s1)?;
            stage1_runs.entry(text).or_insert_with(|| s1.clone());
            let last = if variant.stage2 {
                let args = ["train", "stage2", "--config", &config, "--from", &s1];
                train_stage(root, &format!("{tag}: stage2"), &args, &s2)?;
                &s2
            } else {
                &s1
            };
            if !Path::new(&bundle).join("span_nav.json").exists() {
                run(root, &format!("{tag}: export"), &["train", "export", "--from", last, "--out", &bundle])?;
            }
            // Always run: a finished evaluation only re-reads its records, and one whose split has
            // grown since (more test scenes in the data config) evaluates the new episodes.
            closed_loop(root, &format!("{tag}: eval"), &["--bundle", &bundle], &args.eval_config, &eval)?;
            let open = rel("open-loop.json");
            if !Path::new(&open).exists() {
                let args = [
                    "eval",
                    "open-loop",
                    "--bundle",
                    &bundle,
                    "--dataset",
                    dataset,
                    "--split",
                    "val",
                    "--out",
                    &open,
                ];
                run(root, &format!("{tag}: open loop"), &args)?;
            }
            let mut scores = read_json(&Path::new(&eval).join("report.json"))?["all"].clone();
            let open = read_json(Path::new(&open))?;
            scores["open_loop_l_act"] = open["all"]["l_act"].clone();
            mean_trajectory = open["all"]["l_act_mean_trajectory"].as_f64();
            per_seed.push(scores);
        }
        rows.push(Row::over_seeds(variant.name, &per_seed));
    }
    let baselines = [
        ("privileged", "privileged"),
        ("straight", "straight"),
        ("straight-oracle", "straight, told VLN's goal (oracle)"),
    ];
    for (policy, name) in baselines {
        let eval = out.join(policy);
        let dir = eval.to_string_lossy().into_owned();
        closed_loop(root, &format!("{policy} baseline"), &["--policy", policy], &args.eval_config, &dir)?;
        rows.push(Row::over_seeds(name, &[read_json(&eval.join("report.json"))?["all"].clone()]));
    }
    let reference = mean_trajectory.map_or(String::new(), |l| {
        format!(" The validation split's mean trajectory (plans that ignore the inputs) scores open-loop L_act {l:.3}.")
    });
    let headings: Vec<&str> = COLUMNS.iter().map(|(_, heading)| *heading).collect();
    let mut table = format!(
        "Ablations on {}, closed loop on the test split ({}), {} seed(s); mean ± sample std over seeds; \
         open-loop L_act on the validation split of {dataset} (`eval open-loop`).{reference}\n\n| variant | {} |\n|---|{}\n",
        args.config,
        args.eval_config,
        args.seeds,
        headings.join(" | "),
        "---|".repeat(headings.len())
    );
    for row in &rows {
        table += &row.markdown();
    }
    std::fs::write(out.join("table.md"), &table)?;
    let json_rows: Vec<Value> = rows.iter().map(Row::json).collect();
    let summary = json!({"seeds": args.seeds, "mean_trajectory_l_act": mean_trajectory, "rows": json_rows});
    std::fs::write(out.join("table.json"), serde_json::to_string_pretty(&summary)?)?;
    println!("\n{table}");
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config(name: &str) -> Table {
        let path = crate::repo_root().unwrap().join("configs").join(name);
        std::fs::read_to_string(path).unwrap().parse().unwrap()
    }

    fn base() -> Table {
        config("tiny.toml")
    }

    #[test]
    fn a_variant_changes_its_keys_the_seed_and_the_steps_only() {
        let args = AblateArgs { stage1_steps: Some(7), ..AblateArgs::default() };
        let all = variants();
        let cot = all.iter().find(|v| v.name == "w/o CoT").unwrap();
        let config: Table = variant_config(&base(), cot, 1, &args).unwrap().parse().unwrap();
        assert_eq!(config["seed"].as_integer(), Some(1));
        assert_eq!(config["span_nav"]["cot"].as_bool(), Some(false));
        assert_eq!(config["stage1"]["steps"].as_integer(), Some(7));
        assert_eq!(config["stage2"]["steps"], base()["stage2"]["steps"]);
        assert_eq!(config["span_nav"]["occupancy"], base()["span_nav"]["occupancy"]);
        let bad = Variant { name: "bad", changes: vec![("nowhere", "x", 1.into())], stage2: true };
        let e = variant_config(&base(), &bad, 0, &args).unwrap_err().to_string();
        assert!(e.contains("configs/tiny.toml") && e.contains("[nowhere]"), "{e}");
    }

    #[test]
    fn the_base_config_names_the_dataset_and_the_vq_vae_the_variants_reuse() {
        assert_eq!(base_inputs(&base(), "tiny").unwrap(), ("data/tiny", "runs/vqvae"));
        assert_eq!(base_inputs(&config("small.toml"), "small").unwrap(), ("data/small", "runs/small/vqvae"));
        let e = base_inputs(&"seed = 1".parse().unwrap(), "c.toml").unwrap_err().to_string();
        assert!(e.contains("c.toml") && e.contains("dataset"), "{e}");
    }

    #[test]
    fn w_o_stage_two_trains_the_full_model_s_stage_one() {
        let args = AblateArgs { seeds: 1, ..AblateArgs::default() };
        let all = variants();
        let config =
            |name: &str| variant_config(&base(), all.iter().find(|v| v.name == name).unwrap(), 0, &args);
        assert_eq!(config("full").unwrap(), config("w/o stage II").unwrap());
        assert_ne!(config("full").unwrap(), config("w/o CoT").unwrap());
    }

    #[test]
    fn a_row_gives_each_column_over_the_seeds_that_have_it() {
        let seeds = [json!({"sr": 0.5, "ne": 2.0}), json!({"sr": 1.0, "ne": 4.0, "occupancy_iou": null})];
        let row = Row::over_seeds("v", &seeds);
        let (sr, ne) = (mean_spread(&[0.5, 1.0]), mean_spread(&[2.0, 4.0]));
        assert_eq!(row.cells, vec![None, Some(sr), None, Some(ne), None]);
        assert_eq!(
            row.markdown(),
            format!("| v | - | 0.750 ± {:.3} | - | 3.000 ± {:.3} | - |\n", sr.1, ne.1)
        );
        assert_eq!(row.json()["sr"]["mean"], 0.75);
        assert_eq!(row.json()["spl"], Value::Null);
    }

    #[test]
    fn spread_is_the_sample_standard_deviation() {
        assert_eq!(mean_spread(&[0.5]), (0.5, 0.0));
        let (m, s) = mean_spread(&[1.0, 2.0, 3.0, 4.0]);
        assert!((m - 2.5).abs() < 1e-12 && (s - (5.0f64 / 3.0).sqrt()).abs() < 1e-12);
    }
}
