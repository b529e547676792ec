//! `train vlm-pretrain` end to end on a micro dataset: the run-directory contract, an HF-layout
//! VLM that equals the trained one and that stage 1 starts from, an exact resume, falling
//! losses, the goal targets of the frame rows, and errors before any step.

use std::fs;
use std::path::{Path, PathBuf};

use burn::prelude::*;
use model::backend::BackendKind;
use model::qwen3vl::{Qwen3VlConfig, load_model_dir};
use serde_json::Value;
use train::world::{WorldArgs, WorldModel, run};

mod common;

use common::serial;

fn repo() -> PathBuf {
    let package = std::env::var_os("CARGO_MANIFEST_DIR").expect("cargo test sets CARGO_MANIFEST_DIR");
    PathBuf::from(package).join("../..")
}

/// A dataset with a 4 × 30 × 20 grid, 16 × 16 frames, depth, QA and (two to one) VLN episodes.
fn micro_dataset() -> PathBuf {
    static DIR: std::sync::OnceLock<(tempfile::TempDir, PathBuf)> = std::sync::OnceLock::new();
    common::micro_dataset(&DIR, |c| {
        c.indoor_scenes = 4;
        c.val_scenes = 2;
        c.tasks.vln = 1.0;
        c.test_scenes = 0;
        c.episodes_per_scene = 3;
        c.qa_per_episode = 1;
        c.annotated_fraction = 0.7;
    })
}

fn write_config(dir: &Path, dataset: &Path, steps: u64, extra: &str) -> PathBuf {
    let path = dir.join("world.toml");
    let text = format!(
        "dataset = {dataset:?}\nseed = 3\n[vqvae.model]\nheight_slices = 4\ngrid = [30, 20]\nchannels = 8\n\
         channel_mult = [1, 2]\nlatent_dim = 8\ncodes = 16\n[vlm]\nconfig = {:?}\n{extra}[tokenizer]\nvocab_size = 300\n\
         [span_nav]\nwaypoints = 8\n[span_nav.history]\nframes = 2\n[span_nav.projector]\nwidth = 32\nheads = 2\n\
         [span_nav.action_head]\nhidden = 64\n\
         [vlm_pretrain]\nsteps = {steps}\nbatch_size = 4\nqa_batch_size = 1\ngrounding_batch_size = 2\n\
         grounding_frames = 3\nbev_pool = 10\nlog_every = 1\ncheckpoint_every = 3\nkeep_checkpoints = 2\n\
         val_rows = 8\nhead_lr = 3e-3\n[vlm_pretrain.loss]\ngoal = 1.0\n[vlm_pretrain.optim]\nlr = 2e-3\nmin_lr = 1e-4\nwarmup_steps = 2\n\
         grad_clip = 10.0\n\
         [stage1]\nsteps = 1\nbatch_size = 2\nqa_batch_size = 1\nlog_every = 1\ncheckpoint_every = 1\n\
         val_rows = 2\ned_init = false\n",
        repo().join("configs/vlm/tiny.json"),
    );
    fs::write(&path, text).unwrap();
    path
}

fn args(config: Option<PathBuf>, out: &Path, max_steps: Option<u64>, resume: bool) -> WorldArgs {
    WorldArgs { config, out: out.to_owned(), backend: BackendKind::Flex, max_steps, resume }
}

fn train_records(out: &Path) -> Vec<Value> {
    fs::read_to_string(out.join("metrics.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str::<Value>(l).unwrap())
        .filter(|r| r["kind"] == "train")
        .collect()
}

/// The training records without their timing, which differs between runs.
fn timeless_records(out: &Path) -> Vec<Value> {
    train_records(out)
        .into_iter()
        .map(|mut r| {
            r.as_object_mut().unwrap().remove("samples_per_second");
            r
        })
        .collect()
}

#[test]
fn pretraining_writes_the_trained_vlm_in_hf_layout_and_stage1_starts_from_it() {
    let _guard = serial();
    let tmp = tempfile::tempdir().unwrap();
    let config = write_config(tmp.path(), &micro_dataset(), 30, "");
    let out = tmp.path().join("vlm");
    let report = run(&args(Some(config), &out, None, false)).unwrap();
    for file in
        ["config.toml", "metrics.jsonl", "report.json", "config.json", "model.safetensors", "tokenizer.json"]
    {
        assert!(out.join(file).is_file(), "{file}");
    }
    assert_eq!(report.steps, 30);
    for (name, value) in [
        ("val_bev", report.val_bev),
        ("val_bev_constant", report.val_bev_constant),
        ("val_bev_iou", report.val_bev_iou),
        ("val_qa", report.val_qa),
        ("val_grounding", report.val_grounding),
        ("val_grounding_accuracy", report.val_grounding_accuracy),
        ("val_goal", report.val_goal),
        ("val_goal_constant", report.val_goal_constant),
    ] {
        assert!(value.is_some_and(f64::is_finite), "{name}: {value:?}");
    }
    assert!(report.val_depth.is_finite() && report.val_depth_constant > 0.0, "{report:?}");

    // Every term is logged and falls from the random start (the heads first learn the world's
    // mean depth, how empty it is and where goals lie; the answers their words).
    let records = train_records(&out);
    assert_eq!(records.len(), 30);
    for term in ["loss", "depth", "bev", "qa", "grounding", "goal"] {
        // A step's batch may hold no row with an occupancy label: its record has no `bev`.
        let mean = |rs: &[Value]| {
            let values: Vec<f64> = rs.iter().filter_map(|r| r[term].as_f64()).collect();
            assert!(!values.is_empty(), "{term} is logged");
            values.iter().sum::<f64>() / values.len() as f64
        };
        let (first, last) = (mean(&records[..5]), mean(&records[25..]));
        assert!(last < 0.8 * first, "{term}: {first} → {last}");
    }

    // The HF directory holds the trained VLM: it loads on its own and computes what the final
    // checkpoint's VLM computes.
    let device = Device::flex();
    let vlm = Qwen3VlConfig::load(&out.join("config.json")).unwrap();
    let loaded = load_model_dir(&out, &device).unwrap();
    let mut cells = 0;
    for entry in fs::read_dir(out.join("checkpoints")).unwrap() {
        let dir = entry.unwrap().path();
        if dir.file_name().unwrap().to_str().unwrap().ends_with("30") {
            let train_config: train::config::TrainConfig =
                data::config::load_toml(&dir.join("config.toml")).unwrap();
            cells = 3 * 2;
            let model = WorldModel::new(&train_config.span_nav, &vlm, cells, true, &device)
                .try_load_file(dir.join("model.bpk"))
                .unwrap();
            let ids = Tensor::<2, Int>::from_data(TensorData::new(vec![7i64, 20, 41, 9], [1, 4]), &device);
            let a = model.nav.vlm.model.language_model.embed(ids.clone()).into_data();
            let b = loaded.model.language_model.embed(ids).into_data();
            a.assert_approx_eq::<f32>(&b, burn::tensor::Tolerance::absolute(0.0));
        }
    }
    assert_eq!(cells, 6, "the step-30 checkpoint is kept");

    // Stage 1 starts from it: its tokenizer and config are the pretrained run's.
    let stage_config = write_config(tmp.path(), &micro_dataset(), 30, &format!("weights = {out:?}\n"));
    let s1 = tmp.path().join("s1");
    train::span::run(&train::span::StageArgs {
        stage: train::span::StageKind::One,
        config: Some(stage_config),
        from: None,
        out: s1.clone(),
        backend: BackendKind::Flex,
        max_steps: None,
        resume: false,
    })
    .unwrap();
    assert_eq!(fs::read(s1.join("tokenizer.json")).unwrap(), fs::read(out.join("tokenizer.json")).unwrap());
    assert_eq!(fs::read(s1.join("vlm.json")).unwrap(), fs::read(out.join("config.json")).unwrap());
}

#[test]
fn a_resumed_run_equals_the_uninterrupted_one() {
    let _guard = serial();
    let tmp = tempfile::tempdir().unwrap();
    let config = write_config(tmp.path(), &micro_dataset(), 6, "");
    let whole = tmp.path().join("whole");
    run(&args(Some(config.clone()), &whole, None, false)).unwrap();
    let split = tmp.path().join("split");
    run(&args(Some(config), &split, Some(3), false)).unwrap();
    run(&args(None, &split, None, true)).unwrap();
    assert_eq!(timeless_records(&split), timeless_records(&whole));
    assert_eq!(
        fs::read(split.join("model.safetensors")).unwrap(),
        fs::read(whole.join("model.safetensors")).unwrap()
    );
}

#[test]
fn a_run_resumed_inside_a_logging_window_writes_the_same_records() {
    let _guard = serial();
    let tmp = tempfile::tempdir().unwrap();
    let config = write_config(tmp.path(), &micro_dataset(), 6, "");
    let text = fs::read_to_string(&config).unwrap().replace("log_every = 1\n", "log_every = 3\n");
    fs::write(&config, text.replace("checkpoint_every = 3\n", "checkpoint_every = 4\n")).unwrap();
    let whole = tmp.path().join("whole");
    run(&args(Some(config.clone()), &whole, None, false)).unwrap();
    // Stopped after step 5, then the step-5 checkpoint lost: what a kill at step 5 leaves.
    let killed = tmp.path().join("killed");
    run(&args(Some(config), &killed, Some(5), false)).unwrap();
    fs::remove_dir_all(killed.join("checkpoints/step-00000005")).unwrap();
    run(&args(None, &killed, None, true)).unwrap();
    let records = timeless_records(&whole);
    assert_eq!(records.iter().map(|r| r["step"].as_u64().unwrap()).collect::<Vec<_>>(), [3, 6]);
    assert_eq!(timeless_records(&killed), records);
}

#[test]
fn bad_input_is_refused_before_any_step() {
    let _guard = serial();
    let tmp = tempfile::tempdir().unwrap();
    // A zero count names its key.
    let config = write_config(tmp.path(), &micro_dataset(), 0, "");
    let e = format!("{:#}", run(&args(Some(config), &tmp.path().join("b"), None, false)).unwrap_err());
    assert!(e.contains("vlm_pretrain.steps"), "{e}");
    // A dataset without depth (format v1, or steps written without it) is refused, naming a step.
    let copy = tmp.path().join("nodepth");
    copy_dir(&micro_dataset(), &copy);
    let episodes = fs::read_to_string(copy.join("episodes.jsonl")).unwrap();
    let stripped: Vec<String> = episodes
        .lines()
        .map(|line| {
            let mut v: Value = serde_json::from_str(line).unwrap();
            for step in v["steps"].as_array_mut().unwrap() {
                step.as_object_mut().unwrap().remove("depth");
            }
            v.to_string()
        })
        .collect();
    fs::write(copy.join("episodes.jsonl"), stripped.join("\n") + "\n").unwrap();
    let config = write_config(tmp.path(), &copy, 2, "");
    let e = format!("{:#}", run(&args(Some(config), &tmp.path().join("c"), None, false)).unwrap_err());
    assert!(e.contains("no depth") && e.contains("step 0"), "{e}");
}

/// A frame row's goal target is the goal its prompt restates, for exactly the goal-conditioned
/// rows; VLN rows, whose prompt states none, get none.
#[test]
fn frame_rows_carry_the_goal_their_prompt_states() {
    use model::span_nav::{SpanNav, nav_suffix, step_goal};
    use train::world::rows::WorldRows;
    use train::world::targets::goal_features;
    let tmp = tempfile::tempdir().unwrap();
    let dataset = data::dataset::Dataset::open(&micro_dataset()).unwrap();
    let corpus = train::span::samples::Corpus::load(&dataset, "train", false, &[]).unwrap();
    let config: train::config::TrainConfig =
        data::config::load_toml(&write_config(tmp.path(), &micro_dataset(), 1, "")).unwrap();
    let tokenizer_path = tmp.path().join("tokenizer.json");
    train::span::tokenizer::train_tokenizer(&corpus.texts(), &config.tokenizer, &tokenizer_path).unwrap();
    let tokenizer = model::qwen3vl::tokenizer::Tokenizer::from_file(&tokenizer_path).unwrap();
    let vlm = Qwen3VlConfig::load(&repo().join("configs/vlm/tiny.json")).unwrap();
    let device = Device::flex();
    let model = SpanNav::new(&config.span_nav, &vlm, &config.vqvae.model, &device);
    let processor = model::span_nav::image_processor(&vlm);
    let inputs = train::span::batch::Inputs {
        dataset: &dataset,
        corpus: &corpus,
        tokenizer: &tokenizer,
        processor: &processor,
        no_occupancy: &[],
    };
    let drawn = WorldRows::new(&dataset, &corpus).unwrap().draw_frames(12, &mut data::rng::Rng::new(5));
    let batch = inputs.frames(&model, &drawn, 10, &device).unwrap();
    let mut want_rows = Vec::new();
    let mut want = Vec::new();
    for (r, row) in drawn.iter().enumerate() {
        let episode = &corpus.episodes[row.episode];
        let goal = step_goal(true, episode.task, episode.goal, &episode.steps[row.step].pose);
        assert_eq!(batch.rows[r].suffix, tokenizer.encode(&nav_suffix(goal)).unwrap(), "row {r}");
        if let Some(g) = goal {
            want_rows.push(r);
            want.extend(goal_features(g));
        }
    }
    assert!(!want_rows.is_empty() && want_rows.len() < drawn.len(), "both kinds drawn: {want_rows:?}");
    let (targets, rows) = batch.goal.expect("goal rows were drawn");
    assert_eq!(rows, want_rows);
    assert_eq!(targets.dims(), [rows.len(), 3]);
    assert_eq!(targets.into_data().try_to_vec::<f32>().unwrap(), want);
}

fn copy_dir(from: &Path, to: &Path) {
    fs::create_dir_all(to).unwrap();
    for entry in fs::read_dir(from).unwrap() {
        let entry = entry.unwrap();
        let target = to.join(entry.file_name());
        if entry.file_type().unwrap().is_dir() {
            copy_dir(&entry.path(), &target);
        } else {
            fs::copy(entry.path(), target).unwrap();
        }
    }
}
