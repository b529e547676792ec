//! `train vqvae` end to end on a micro dataset: the run directory contract, an exact resume, and
//! the errors a user meets first.

use std::fs;
use std::path::{Path, PathBuf};

use model::backend::BackendKind;
use serde_json::{Value, json};
use train::vqvae::{VqVaeArgs, run};

mod common;

use common::serial;

/// A dataset with a 4 × 30 × 20 grid, made once per test binary.
fn micro_dataset() -> PathBuf {
    static DIR: std::sync::OnceLock<(tempfile::TempDir, PathBuf)> = std::sync::OnceLock::new();
    common::micro_dataset(&DIR, |c| {
        c.indoor_scenes = 3;
        c.episodes_per_scene = 2;
        c.qa_per_episode = 0;
    })
}

fn write_config(dir: &Path, dataset: &Path, extra: &str) -> PathBuf {
    let path = dir.join("vqvae.toml");
    let text = format!(
        "dataset = {dataset:?}\nseed = 3\n[vqvae]\nbatch_size = 4\nepochs = 2\nlog_every = 1\n\
         checkpoint_every = 3\nkeep_checkpoints = 2\nreinit_dead_every = 4\n{extra}\
         [vqvae.model]\nheight_slices = 4\ngrid = [30, 20]\nchannels = 8\nchannel_mult = [1, 2]\n\
         latent_dim = 8\ncodes = 16\n[vqvae.optim]\nwarmup_steps = 2\nlr = 3e-3\n"
    );
    fs::write(&path, text).unwrap();
    path
}

fn args(config: Option<PathBuf>, out: &Path, max_steps: Option<u64>, resume: bool) -> VqVaeArgs {
    VqVaeArgs { config, out: out.to_owned(), backend: BackendKind::Flex, max_steps, resume }
}

fn records(out: &Path, kind: &str) -> Vec<Value> {
    fs::read_to_string(out.join("metrics.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str::<Value>(l).unwrap())
        .filter(|r| r["kind"] == kind)
        .collect()
}

#[test]
fn a_run_keeps_the_contract_and_resuming_continues_exactly() {
    let _turn = serial();
    let dataset = micro_dataset();
    let tmp = tempfile::tempdir().unwrap();
    let config = write_config(tmp.path(), &dataset, "");

    let straight = tmp.path().join("straight");
    let report = run(&args(Some(config.clone()), &straight, Some(8), false)).unwrap();
    assert_eq!(report.steps, 8);
    for name in ["config.toml", "metrics.jsonl", "report.json", "model.safetensors"] {
        assert!(straight.join(name).is_file(), "{name}");
    }
    let checkpoints: Vec<String> = fs::read_dir(straight.join("checkpoints"))
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .collect::<std::collections::BTreeSet<_>>()
        .into_iter()
        .collect();
    assert_eq!(checkpoints, vec!["step-00000006", "step-00000008"], "the last two are kept");
    let report_json: Value =
        serde_json::from_str(&fs::read_to_string(straight.join("report.json")).unwrap()).unwrap();
    for key in ["val_iou", "val_iou_quantized", "codebook_perplexity", "codebook_usage"] {
        let v = report_json[key].as_f64().unwrap_or_else(|| panic!("report.json lacks {key}"));
        assert!(v.is_finite() && v >= 0.0, "{key} = {v}");
    }
    let train = records(&straight, "train");
    assert_eq!(
        train.iter().map(|r| r["step"].as_u64().unwrap()).collect::<Vec<_>>(),
        (1..=8).collect::<Vec<_>>()
    );
    for key in ["loss", "bce", "lovasz", "vq", "lr", "grad_norm"] {
        assert!(train.iter().all(|r| r[key].as_f64().is_some_and(f64::is_finite)), "{key}");
    }

    // The same run killed after step 5 but before its checkpoint (the last is at 3, metrics run
    // to 5), then resumed to 8.
    let resumed = tmp.path().join("resumed");
    run(&args(Some(config.clone()), &resumed, Some(5), false)).unwrap();
    fs::remove_dir_all(resumed.join("checkpoints/step-00000005")).unwrap();
    assert_eq!(records(&resumed, "train").len(), 5);
    run(&args(None, &resumed, Some(8), true)).unwrap();
    assert_same_records(&train, &records(&resumed, "train"));

    // Killed before its first checkpoint (its metrics and report stay behind): `--resume` starts
    // it again from step 0 and ends as the uninterrupted run did.
    let restarted = tmp.path().join("restarted");
    run(&args(Some(config.clone()), &restarted, Some(2), false)).unwrap();
    fs::remove_dir_all(restarted.join("checkpoints")).unwrap();
    run(&args(None, &restarted, Some(8), true)).unwrap();
    assert_same_records(&train, &records(&restarted, "train"));
}

#[test]
fn user_errors_name_what_is_wrong() {
    let _turn = serial();
    let dataset = micro_dataset();
    let tmp = tempfile::tempdir().unwrap();
    let config = write_config(tmp.path(), &dataset, "");
    let message = |a: VqVaeArgs| format!("{:#}", run(&a).unwrap_err());

    let err = message(args(None, &tmp.path().join("nothing"), None, true));
    assert!(err.contains("no run to resume"), "{err}");

    let wrong_grid = tmp.path().join("grid.toml");
    fs::write(
        &wrong_grid,
        fs::read_to_string(&config).unwrap().replace("grid = [30, 20]", "grid = [32, 20]"),
    )
    .unwrap();
    let out = tmp.path().join("grid-run");
    let err = message(args(Some(wrong_grid), &out, None, false));
    assert!(err.contains("grid.toml") && err.contains("vqvae.model") && err.contains("[30, 20]"), "{err}");
    assert!(!out.exists(), "a refused run leaves no directory");

    let missing = tmp.path().join("missing.toml");
    fs::write(&missing, "dataset = \"/no/such/dataset\"\n").unwrap();
    let err = message(args(Some(missing), &tmp.path().join("m"), None, false));
    assert!(err.contains("missing.toml") && err.contains("/no/such/dataset"), "{err}");

    let out = tmp.path().join("twice");
    run(&args(Some(config.clone()), &out, Some(1), false)).unwrap();
    let err = message(args(Some(config.clone()), &out, Some(1), false));
    assert!(err.contains("--resume"), "{err}");
    let other = tmp.path().join("other");
    fs::create_dir(&other).unwrap();
    let changed = write_config(&other, &dataset, "[vqvae.loss]\nbce = 5.0\n");
    let err = message(args(Some(changed), &out, Some(2), true));
    assert!(err.contains("differs"), "{err}");

    // The run keeps its dataset's fingerprint; a dataset that changed since is refused on resume,
    // with the file that changed named (here the kept hash of the episodes is another's).
    let kept = out.join("dataset.json");
    let mut fingerprint: Value = serde_json::from_str(&fs::read_to_string(&kept).unwrap()).unwrap();
    let files = fingerprint["files"].as_array().unwrap();
    assert_eq!(files.len(), 4, "{fingerprint}");
    assert!(files.iter().all(|f| f[1].as_str().unwrap().len() == 64), "SHA-256 in hex: {fingerprint}");
    assert_eq!(fingerprint["counts"]["episodes"], json!(records_in(&dataset, "episodes.jsonl")));
    fingerprint["files"][1][1] = json!("0".repeat(64));
    fs::write(&kept, fingerprint.to_string()).unwrap();
    let err = message(args(None, &out, Some(2), true));
    assert!(err.contains("dataset changed") && err.contains("episodes.jsonl has SHA-256"), "{err}");
    assert!(err.contains("resume against the dataset it started with"), "{err}");
}

/// `again` holds the records of `want`, no more and no fewer, each step's loss equal to 1e-5.
fn assert_same_records(want: &[Value], again: &[Value]) {
    assert_eq!(again.len(), want.len(), "no duplicated, stale or missing records: {again:?}");
    for (a, b) in want.iter().zip(again) {
        assert_eq!(a["step"], b["step"]);
        let (x, y) = (a["loss"].as_f64().unwrap(), b["loss"].as_f64().unwrap());
        assert!((x - y).abs() <= 1e-5 * x.abs().max(1.0), "step {}: {x} vs {y}", a["step"]);
    }
}

/// Lines of `file` in the dataset `root`.
fn records_in(root: &Path, file: &str) -> usize {
    fs::read_to_string(root.join(file)).unwrap().lines().count()
}

#[cfg(feature = "ndarray")]
#[test]
fn tiny_pretraining_runs_on_ndarray() {
    let _turn = serial();
    let dataset = micro_dataset();
    let tmp = tempfile::tempdir().unwrap();
    let config = write_config(tmp.path(), &dataset, "");
    let out = tmp.path().join("ndarray");
    let report =
        run(&VqVaeArgs { backend: BackendKind::Ndarray, ..args(Some(config), &out, Some(8), false) })
            .unwrap();
    assert_eq!(report.backend, BackendKind::Ndarray);
    let train = records(&out, "train");
    let loss = |r: &Value| r["loss"].as_f64().unwrap();
    assert!(loss(&train[7]) < loss(&train[0]), "the loss falls: {} → {}", loss(&train[0]), loss(&train[7]));
    assert!(report.val_iou > 0.0 && report.val_iou <= 1.0);
}
