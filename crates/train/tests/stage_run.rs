//! `train stage1` and `train stage2` end to end on a micro dataset: the run-directory contract,
//! falling losses, an exact resume, and errors before any step.

use std::fs;
use std::path::{Path, PathBuf};

use model::backend::BackendKind;
use serde_json::Value;
use train::span::{StageArgs, StageKind, run};

mod common;

use common::serial;

/// The repository, found from the package directory cargo gives the running test (`env!`'s is
/// the one the binary was built in, which a target directory shared with another checkout can
/// hand back unchanged). Not in `common`: `vqvae_run.rs` shares that module and reads no
/// repository file.
fn repo() -> PathBuf {
    let package = std::env::var_os("CARGO_MANIFEST_DIR").expect("cargo test sets CARGO_MANIFEST_DIR");
    PathBuf::from(package).join("../..")
}

/// A dataset with a 4 × 30 × 20 grid, 16 × 16 frames and QA, made once per test binary.
fn micro_dataset() -> PathBuf {
    static DIR: std::sync::OnceLock<(tempfile::TempDir, PathBuf)> = std::sync::OnceLock::new();
    common::micro_dataset(&DIR, |c| {
        c.indoor_scenes = 3;
        c.val_scenes = 1;
        c.test_scenes = 0;
        c.episodes_per_scene = 2;
        c.qa_per_episode = 1;
        c.annotated_fraction = 0.7;
    })
}

/// One preprocessed 16 × 16 camera frame (grid [1, 2, 2]) of the tiny VLM (patch 8).
fn frame(device: &burn::prelude::Device) -> model::qwen3vl::Visual {
    let values: Vec<f32> = (0..4 * 384).map(|i| ((i as f32) * 0.01).sin()).collect();
    model::qwen3vl::Visual {
        pixel_values: burn::prelude::Tensor::from_data(
            burn::prelude::TensorData::new(values, [4, 384]),
            device,
        ),
        grids: vec![[1, 2, 2]],
    }
}

fn vlm_config() -> PathBuf {
    repo().join("configs/vlm/tiny.json")
}

fn write_config(dir: &Path, steps: u64, extra: &str) -> PathBuf {
    write_config_for(dir, &micro_dataset(), steps, extra)
}

fn write_config_for(dir: &Path, dataset: &Path, steps: u64, extra: &str) -> PathBuf {
    let path = dir.join("stages.toml");
    let stage = |name: &str| {
        format!(
            "[{name}]\nsteps = {steps}\nbatch_size = 3\nqa_batch_size = 1\nlog_every = 1\ncheckpoint_every = 3\n\
             keep_checkpoints = 2\nval_rows = 4\nhead_lr = 3e-3\ned_init = false\n[{name}.optim]\nlr = 2e-3\n\
             min_lr = 1e-4\nwarmup_steps = 2\ngrad_clip = 10.0\n"
        )
    };
    let text = format!(
        "dataset = {:?}\nseed = 5\n[vqvae.model]\nheight_slices = 4\ngrid = [30, 20]\nchannels = 8\n\
         channel_mult = [1, 2]\nlatent_dim = 8\ncodes = 16\n[vlm]\nconfig = {:?}\n[tokenizer]\nvocab_size = 300\n\
         [span_nav]\nwaypoints = 8\n[span_nav.history]\nframes = 2\n[span_nav.projector]\nwidth = 32\nheads = 2\n\
         [span_nav.action_head]\nhidden = 64\n{extra}{}{}",
        dataset,
        vlm_config(),
        stage("stage1"),
        stage("stage2"),
    );
    fs::write(&path, text).unwrap();
    path
}

fn args(
    stage: StageKind,
    config: Option<PathBuf>,
    out: &Path,
    from: Option<PathBuf>,
    max_steps: Option<u64>,
    resume: bool,
) -> StageArgs {
    StageArgs { stage, config, from, out: out.to_owned(), backend: BackendKind::Flex, max_steps, resume }
}

fn train_records(out: &Path) -> Vec<Value> {
    fs::read_to_string(out.join("metrics.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str::<Value>(l).unwrap())
        .filter(|r| r["kind"] == "train")
        .collect()
}

#[test]
fn both_stages_keep_the_contract_and_every_loss_but_the_action_falls() {
    let _guard = serial();
    let tmp = tempfile::tempdir().unwrap();
    let config = write_config(tmp.path(), 80, "");
    let s1 = tmp.path().join("s1");
    let report = run(&args(StageKind::One, Some(config.clone()), &s1, None, None, false)).unwrap();
    for file in
        ["config.toml", "metrics.jsonl", "report.json", "model.bpk", "tokenizer.json", "vlm.json", "loss.png"]
    {
        assert!(s1.join(file).is_file(), "{file}");
    }
    assert_eq!(report.steps, 80);
    // Every validation figure applies to the full model on annotated rows.
    for (name, value) in [
        ("val_act_teacher", report.val_act_teacher),
        ("val_occ", report.val_occ),
        ("val_iou", report.val_iou),
        ("val_latent", report.val_latent),
        ("val_latent_constant", report.val_latent_constant),
        ("val_qa", report.val_qa),
    ] {
        assert!(value.is_some_and(f64::is_finite), "{name}: {value:?}");
    }
    assert!(report.val_latent_constant.unwrap() > 0.0);
    let text = fs::read_to_string(s1.join("metrics.jsonl")).unwrap();
    let val: Value = serde_json::from_str(text.lines().last().unwrap()).unwrap();
    assert_eq!(val["kind"], "val");
    for (key, value) in
        [("latent_constant", report.val_latent_constant), ("act_teacher", report.val_act_teacher)]
    {
        assert!((val[key].as_f64().unwrap() - value.unwrap()).abs() < 1e-12, "{key}: {val}");
    }
    let records = train_records(&s1);
    assert_eq!(records.len(), 80);
    // A 16 × 16 frame is one visual token, so occupancy and trajectory can mostly learn the
    // scenes' prior here: occupancy's bar is lower, and the action error (batches of 3 rows of
    // very different trajectories) is only checked to stay finite and bounded; the tiny
    // dataset's run (docs/training.md) shows them falling.
    let act: Vec<f64> = records.iter().map(|r| r["act"].as_f64().unwrap()).collect();
    assert!(act.iter().all(|a| a.is_finite() && *a < 10.0), "{act:?}");
    for (term, bar) in [("loss", 0.7), ("occ", 0.9), ("latent", 0.7), ("qa", 0.7)] {
        assert!(records[0][term].is_number(), "{term} is logged");
        let first: f64 = records[..5].iter().map(|r| r[term].as_f64().unwrap()).sum::<f64>() / 5.0;
        let tail: f64 = records[70..].iter().map(|r| r[term].as_f64().unwrap()).sum::<f64>() / 10.0;
        assert!(tail < bar * first, "stage 1 {term}: {first} → {tail}");
    }
    // The exported bundle loads through `crates/model` alone and plans like the trained model.
    let bundle = tmp.path().join("bundle");
    let loaded = export_plans_like_the_run(&s1, &bundle);
    // Raw camera frames through the bundle's processor, as a robot would send them.
    let camera = image::RgbImage::from_fn(16, 16, |x, y| image::Rgb([(x * 16) as u8, (y * 16) as u8, 128]));
    let mut session = model::span_nav::PlannerSession::new(&loaded.model, vec![1, 2], 0);
    for _ in 0..3 {
        let plan = session.step_images(std::slice::from_ref(&camera), &[3], &loaded.processor).unwrap();
        assert_eq!(plan.occupancy_logits.unwrap().dims(), [4, 30, 20]);
    }
    assert!(train::span::export(&s1, &bundle).is_err(), "an existing bundle is not overwritten");
    let s2 = tmp.path().join("s2");
    let report = run(&args(StageKind::Two, Some(config), &s2, Some(s1.clone()), Some(10), false)).unwrap();
    assert_eq!(report.steps, 10);
    let records = train_records(&s2);
    assert!(records[0].get("latent").is_none(), "stage 2 has no latent loss");
    assert!(records[0]["occ"].is_number() && records[0]["act"].is_number());
    assert_eq!(fs::read(s1.join("tokenizer.json")).unwrap(), fs::read(s2.join("tokenizer.json")).unwrap());
}

/// Exports `run` into `bundle`, loads it through `crates/model` alone and checks that it plans
/// like the run's own checkpoint.
fn export_plans_like_the_run(run: &Path, bundle: &Path) -> model::span_nav::Bundle {
    train::span::export(run, bundle).unwrap();
    let loaded = model::span_nav::load_bundle(bundle, &burn::prelude::Device::flex()).unwrap();
    let trained = {
        use burn::module::Module;
        let vlm = model::qwen3vl::Qwen3VlConfig::load(&run.join("vlm.json")).unwrap();
        model::span_nav::SpanNav::new(
            &loaded.config.span_nav,
            &vlm,
            &loaded.config.vqvae,
            &burn::prelude::Device::flex(),
        )
        .try_load_file(run.join("model.bpk"))
        .unwrap()
    };
    let plan = |m: &model::span_nav::SpanNav| {
        let views = frame(&burn::prelude::Device::flex());
        let plan = model::span_nav::PlannerSession::new(m, vec![1, 2, 3], 0).step(&views, &[4]).unwrap();
        (plan.trajectory, plan.stop_probability)
    };
    let ((a, stop_a), (b, stop_b)) = (plan(&loaded.model), plan(&trained));
    assert_eq!(stop_a.is_some(), loaded.config.span_nav.action_head.stop);
    assert!(stop_a.zip(stop_b).is_none_or(|(x, y)| (x - y).abs() < 1e-5), "{stop_a:?} vs {stop_b:?}");
    assert_eq!(a.len(), 8);
    for (wa, wb) in a.iter().zip(&b) {
        for k in 0..3 {
            assert!((wa[k] - wb[k]).abs() < 1e-5, "{a:?} vs {b:?}");
        }
    }
    loaded
}

#[test]
fn a_head_with_modes_and_a_stop_output_trains_on_its_terms_and_exports() {
    let _guard = serial();
    let tmp = tempfile::tempdir().unwrap();
    let config = write_config(tmp.path(), 6, "modes = 3\nstop = true\n[stage1.loss]\nother_modes = 0.1\n");
    let s1 = tmp.path().join("s1");
    let report = run(&args(StageKind::One, Some(config), &s1, None, None, false)).unwrap();
    let records = train_records(&s1);
    // The scores' cross entropy over three modes starts at ln 3 (scores near zero at
    // initialisation), as the stop's binary cross entropy starts near ln 2.
    let (mode, stop) = (records[0]["act_mode"].as_f64().unwrap(), records[0]["stop"].as_f64().unwrap());
    assert!((mode - 3f64.ln()).abs() < 0.2 && (stop - 2f64.ln()).abs() < 0.3, "{}", records[0]);
    for record in &records {
        for term in ["act", "act_mode", "stop"] {
            assert!(record[term].as_f64().is_some_and(|v| v.is_finite() && v >= 0.0), "{term}: {record}");
        }
    }
    assert!(report.val_stop.is_some_and(|v| v.is_finite() && v > 0.0), "{:?}", report.val_stop);
    let bundle = tmp.path().join("bundle");
    let loaded = export_plans_like_the_run(&s1, &bundle);
    assert_eq!(
        (loaded.config.span_nav.action_head.modes, loaded.config.span_nav.action_head.stop),
        (3, true)
    );
    // A bundle config the model cannot be built from is refused before anything is built.
    let path = bundle.join(model::span_nav::bundle::SPAN_CONFIG);
    let text = fs::read_to_string(&path).unwrap().replace("\"modes\": 3", "\"modes\": 0");
    fs::write(&path, text).unwrap();
    let err =
        model::span_nav::load_bundle(&bundle, &burn::prelude::Device::flex()).err().unwrap().to_string();
    assert!(err.contains("span_nav.json") && err.contains("span_nav.action_head.modes"), "{err}");
}

#[test]
fn resuming_reproduces_the_uninterrupted_run() {
    let _guard = serial();
    let tmp = tempfile::tempdir().unwrap();
    let config = write_config(tmp.path(), 6, "");
    let straight = tmp.path().join("straight");
    run(&args(StageKind::One, Some(config.clone()), &straight, None, None, false)).unwrap();
    let split = tmp.path().join("split");
    run(&args(StageKind::One, Some(config), &split, None, Some(3), false)).unwrap();
    run(&args(StageKind::One, None, &split, None, None, true)).unwrap();
    let (a, b) = (train_records(&straight), train_records(&split));
    assert_eq!(a.len(), 6);
    assert_eq!(b.len(), 6);
    for (ra, rb) in a.iter().zip(&b) {
        for term in ["loss", "occ", "latent", "act", "qa"] {
            let (x, y) = (ra[term].as_f64().unwrap(), rb[term].as_f64().unwrap());
            assert!((x - y).abs() <= 1e-6 * x.abs().max(1.0), "step {}: {term} {x} vs {y}", ra["step"]);
        }
    }
}

/// A run killed inside a logging window (`log_every` 3 does not divide `checkpoint_every` 4):
/// the checkpoint carries the window so far, and the resumed run's records equal the
/// uninterrupted run's.
#[test]
fn a_run_resumed_inside_a_logging_window_writes_the_same_records() {
    let _guard = serial();
    let tmp = tempfile::tempdir().unwrap();
    let config = write_config(tmp.path(), 6, "");
    let text = fs::read_to_string(&config).unwrap().replace("log_every = 1\n", "log_every = 3\n");
    let text = text.replace("checkpoint_every = 3\n", "checkpoint_every = 4\n");
    fs::write(&config, text).unwrap();
    let straight = tmp.path().join("straight");
    run(&args(StageKind::One, Some(config.clone()), &straight, None, None, false)).unwrap();
    // Stopped after step 5, then the step-5 checkpoint lost: what a kill at step 5 leaves.
    let killed = tmp.path().join("killed");
    run(&args(StageKind::One, Some(config), &killed, None, Some(5), false)).unwrap();
    fs::remove_dir_all(killed.join("checkpoints/step-00000005")).unwrap();
    run(&args(StageKind::One, None, &killed, None, None, true)).unwrap();
    let (a, b) = (train_records(&straight), train_records(&killed));
    assert_eq!(a.iter().map(|r| r["step"].as_u64().unwrap()).collect::<Vec<_>>(), [3, 6]);
    assert_eq!(a.len(), b.len());
    for (ra, rb) in a.iter().zip(&b) {
        for term in ["loss", "occ", "latent", "act", "qa"] {
            let (x, y) = (ra[term].as_f64().unwrap(), rb[term].as_f64().unwrap());
            assert!((x - y).abs() <= 1e-6 * x.abs().max(1.0), "step {}: {term} {x} vs {y}", ra["step"]);
        }
    }
}

/// A stage 2 killed before its first checkpoint starts again with `--resume` alone from the
/// stage-1 run it recorded (`from.json`), and its records and report equal the uninterrupted
/// run's; without a record it asks for `--from`.
#[test]
fn a_stage_2_killed_before_its_first_checkpoint_restarts_from_its_stage_1() {
    let _guard = serial();
    let tmp = tempfile::tempdir().unwrap();
    let config = write_config(tmp.path(), 4, "");
    let stage1 = tmp.path().join("stage1");
    run(&args(StageKind::One, Some(config.clone()), &stage1, None, None, false)).unwrap();
    let straight = tmp.path().join("straight");
    let report =
        run(&args(StageKind::Two, Some(config.clone()), &straight, Some(stage1.clone()), None, false))
            .unwrap();
    // What a kill before the first checkpoint leaves: the run directory without checkpoints.
    let killed = tmp.path().join("killed");
    run(&args(StageKind::Two, Some(config.clone()), &killed, Some(stage1.clone()), Some(1), false)).unwrap();
    fs::remove_dir_all(killed.join("checkpoints")).unwrap();
    fs::remove_file(killed.join("report.json")).unwrap();
    let resumed = run(&args(StageKind::Two, None, &killed, None, None, true)).unwrap();
    let untimed = |out: &Path| {
        let mut records = train_records(out);
        records.iter_mut().for_each(|r| drop(r.as_object_mut().unwrap().remove("samples_per_second")));
        records
    };
    assert_eq!(untimed(&straight), untimed(&killed));
    assert_eq!((resumed.val_act, resumed.first_losses), (report.val_act, report.first_losses));
    // Without the record, a restart needs `--from`.
    fs::remove_dir_all(killed.join("checkpoints")).unwrap();
    fs::remove_file(killed.join("from.json")).unwrap();
    let err = run(&args(StageKind::Two, None, &killed, None, None, true)).unwrap_err();
    assert!(format!("{err:#}").contains("pass --from"), "{err:#}");
}

/// The small version of `cargo xtask chaos`: the `train` binary killed with SIGKILL at several
/// moments of each stage (before and after checkpoints) and rerun with `--resume` to the end;
/// its records and reports equal the uninterrupted runs'.
#[test]
fn stages_killed_at_random_moments_resume_to_the_uninterrupted_runs() {
    let _guard = serial();
    let tmp = tempfile::tempdir().unwrap();
    let config = write_config(tmp.path(), 8, "");
    let straight = tmp.path().join("straight");
    let killed = tmp.path().join("killed");
    let mut landed = 0;
    for (stage, kind) in [("stage1", StageKind::One), ("stage2", StageKind::Two)] {
        let from = (kind == StageKind::Two).then(|| straight.join("stage1"));
        let started = std::time::Instant::now();
        let report =
            run(&args(kind, Some(config.clone()), &straight.join(stage), from, None, false)).unwrap();
        let took = started.elapsed();
        let out = killed.join(stage);
        let command = |resume: bool| {
            let mut c = std::process::Command::new(env!("CARGO_BIN_EXE_train"));
            c.arg(stage).arg("--config").arg(&config).arg("--out").arg(&out);
            if kind == StageKind::Two {
                c.arg("--from").arg(killed.join("stage1"));
            }
            if resume {
                c.arg("--resume");
            }
            c.stdout(std::process::Stdio::null()).stderr(std::process::Stdio::null());
            c
        };
        for fraction in [0.2, 0.5, 0.8, 1.1] {
            if out.join("report.json").exists() {
                break;
            }
            let mut child = command(out.join("config.toml").exists()).spawn().unwrap();
            std::thread::sleep(took.mul_f64(fraction));
            if child.try_wait().unwrap().is_none() {
                child.kill().unwrap();
                landed += 1;
            }
            child.wait().unwrap();
        }
        if !out.join("report.json").exists() {
            assert!(command(out.join("config.toml").exists()).status().unwrap().success());
        }
        let untimed = |dir: &Path| {
            let text = fs::read_to_string(dir.join("metrics.jsonl")).unwrap();
            let mut records: Vec<Value> = text.lines().map(|l| serde_json::from_str(l).unwrap()).collect();
            records.iter_mut().for_each(|r| drop(r.as_object_mut().unwrap().remove("samples_per_second")));
            records
        };
        assert_eq!(untimed(&straight.join(stage)), untimed(&out), "{stage}");
        let resumed: Value =
            serde_json::from_str(&fs::read_to_string(out.join("report.json")).unwrap()).unwrap();
        assert_eq!(resumed["val_act"].as_f64(), Some(report.val_act), "{stage}");
        assert_eq!(resumed["first_losses"], serde_json::to_value(&report.first_losses).unwrap(), "{stage}");
    }
    assert!(landed >= 2, "only {landed} kills landed before the runs ended by themselves");
}

#[test]
fn bad_input_stops_before_any_step() {
    let _guard = serial();
    let tmp = tempfile::tempdir().unwrap();
    let config = write_config(tmp.path(), 4, "[span_nav.projector_]\nwidth = 3\n");
    let out = tmp.path().join("bad");
    let err = run(&args(StageKind::One, Some(config), &out, None, None, false)).unwrap_err();
    assert!(format!("{err:#}").contains("projector_"), "{err:#}");
    assert!(!out.exists(), "no run directory for a bad config");
    let config = write_config(tmp.path(), 4, "");
    let text = fs::read_to_string(&config).unwrap();
    fs::write(&config, text.replacen("ed_init = false", "ed_init = false\nmirror = 1.5", 1)).unwrap();
    let err = run(&args(StageKind::One, Some(config.clone()), &out, None, None, false)).unwrap_err();
    assert!(format!("{err:#}").contains("stage1.mirror"), "{err:#}");
    assert!(!out.exists());
    let redraw_without_goals = text
        .replacen("ed_init = false", "ed_init = false\nstop_goal_redraw = 0.5", 1)
        .replace("[span_nav]\n", "[span_nav]\ngoal_each_step = false\n");
    fs::write(&config, redraw_without_goals).unwrap();
    let err = run(&args(StageKind::One, Some(config.clone()), &out, None, None, false)).unwrap_err();
    assert!(
        format!("{err:#}").contains("stage1.stop_goal_redraw")
            && format!("{err:#}").contains("goal_each_step"),
        "{err:#}"
    );
    assert!(!out.exists());
    let text = text.replace("ed_init = false", "ed_init = true\nvqvae_from = \"nowhere\"");
    fs::write(&config, text).unwrap();
    let err = run(&args(StageKind::One, Some(config.clone()), &out, None, None, false)).unwrap_err();
    assert!(format!("{err:#}").contains("stage1.vqvae_from"), "{err:#}");
    assert!(!out.exists());
    let err = run(&args(StageKind::Two, Some(config), &out, Some(tmp.path().join("missing")), None, false))
        .unwrap_err();
    assert!(format!("{err:#}").contains("stage-1 run") || format!("{err:#}").contains("missing"), "{err:#}");
}

/// A word-level `tokenizer.json` with Qwen's markup at the ids `vlm_config` gives them.
fn word_level_tokenizer(vlm_config: &Value) -> String {
    let id = |key: &str| vlm_config[key].as_u64().unwrap() as u32;
    let specials = [
        ("<|im_start|>", 1),
        ("<|im_end|>", 2),
        ("<|image_pad|>", id("image_token_id")),
        ("<|video_pad|>", id("video_token_id")),
        ("<|vision_start|>", id("vision_start_token_id")),
        ("<|vision_end|>", id("vision_end_token_id")),
    ];
    model::qwen3vl::tokenizer::word_level_json(
        &specials,
        &["the", "to", "go", "Navigate", "goal", "m", "left", "right"],
    )
}

#[test]
fn stage1_starts_from_an_hf_qwen3_vl_directory() {
    let _guard = serial();
    let tmp = tempfile::tempdir().unwrap();
    // An HF directory: a small random Qwen3-VL saved by transformers, and a tokenizer.
    let fixture = repo().join("tests/fixtures/qwen3vl/tied_gqa2");
    let hf = tmp.path().join("hf");
    fs::create_dir_all(&hf).unwrap();
    for file in ["config.json", "model.safetensors"] {
        fs::copy(fixture.join(file), hf.join(file)).unwrap();
    }
    let vlm: Value = serde_json::from_str(&fs::read_to_string(hf.join("config.json")).unwrap()).unwrap();
    fs::write(hf.join("tokenizer.json"), word_level_tokenizer(&vlm)).unwrap();
    // The tiny config with the VLM from `hf`, frozen, so that training keeps its weights.
    let extra = "[stage1.freeze]\nvision = true\nllm = true\n";
    let config = write_config(tmp.path(), 2, extra);
    let text = fs::read_to_string(&config).unwrap();
    let text = text.replace(
        &format!("[vlm]\nconfig = {:?}\n", vlm_config()),
        &format!("[vlm]\nconfig = {:?}\nweights = {hf:?}\n", hf.join("config.json")),
    );
    assert!(text.contains("weights ="));
    fs::write(&config, text).unwrap();
    let s1 = tmp.path().join("s1");
    let report = run(&args(StageKind::One, Some(config), &s1, None, None, false)).unwrap();
    assert_eq!(report.steps, 2);
    assert_eq!(fs::read(s1.join("tokenizer.json")).unwrap(), fs::read(hf.join("tokenizer.json")).unwrap());

    // Every tensor of the checkpoint is in the trained model, unchanged (HF names on export).
    let device = burn::prelude::Device::flex();
    let loaded = {
        use burn::module::Module;
        let vlm = model::qwen3vl::Qwen3VlConfig::load(&s1.join("vlm.json")).unwrap();
        let config: train::config::TrainConfig =
            toml::from_str(&fs::read_to_string(s1.join("config.toml")).unwrap()).unwrap();
        model::span_nav::SpanNav::new(&config.span_nav, &vlm, &config.vqvae.model, &device)
            .try_load_file(s1.join("model.bpk"))
            .unwrap()
    };
    let saved = tmp.path().join("saved.safetensors");
    model::qwen3vl::save::save_weights(&loaded.vlm, &saved).unwrap();
    let (a, b) = (fs::read(fixture.join("model.safetensors")).unwrap(), fs::read(&saved).unwrap());
    let (original, trained) = (
        safetensors::SafeTensors::deserialize(&a).unwrap(),
        safetensors::SafeTensors::deserialize(&b).unwrap(),
    );
    assert!(original.len() > 20);
    for (name, tensor) in original.tensors() {
        let mine = trained.tensor(&name).unwrap_or_else(|_| panic!("{name} missing"));
        assert_eq!(mine.shape(), tensor.shape(), "{name}");
        let to_f32 = |t: &safetensors::tensor::TensorView| -> Vec<f32> {
            match t.dtype() {
                safetensors::Dtype::F32 => {
                    t.data().chunks(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect()
                }
                other => panic!("{name}: {other:?}"),
            }
        };
        assert_eq!(to_f32(&mine), to_f32(&tensor), "{name}");
    }
}

/// The micro dataset's training corpus, a tokenizer trained on its texts and a random tiny model:
/// what `Inputs` needs to turn drawn rows into batches.
struct MicroInputs {
    _dir: tempfile::TempDir,
    dataset: data::dataset::Dataset,
    corpus: train::span::samples::Corpus,
    tokenizer: model::qwen3vl::tokenizer::Tokenizer,
    processor: model::qwen3vl::preprocess::ImageProcessor,
    model: model::span_nav::SpanNav,
    device: burn::prelude::Device,
}

impl MicroInputs {
    fn new() -> Self {
        let dir = tempfile::tempdir().unwrap();
        let dataset = data::dataset::Dataset::open(&micro_dataset()).unwrap();
        let corpus = train::span::samples::Corpus::load(&dataset, "train", true, &[]).unwrap();
        let path = write_config(dir.path(), 1, "");
        let config: train::config::TrainConfig = toml::from_str(&fs::read_to_string(path).unwrap()).unwrap();
        let tokenizer_path = dir.path().join("tokenizer.json");
        train::span::tokenizer::train_tokenizer(&corpus.texts(), &config.tokenizer, &tokenizer_path).unwrap();
        let tokenizer = model::qwen3vl::tokenizer::Tokenizer::from_file(&tokenizer_path).unwrap();
        let vlm = model::qwen3vl::Qwen3VlConfig::load(&vlm_config()).unwrap();
        let device = burn::prelude::Device::flex();
        let model = model::span_nav::SpanNav::new(&config.span_nav, &vlm, &config.vqvae.model, &device);
        let processor = model::span_nav::image_processor(&vlm);
        Self { _dir: dir, dataset, corpus, tokenizer, processor, model, device }
    }

    fn inputs(&self) -> train::span::batch::Inputs<'_> {
        train::span::batch::Inputs {
            dataset: &self.dataset,
            corpus: &self.corpus,
            tokenizer: &self.tokenizer,
            processor: &self.processor,
            no_occupancy: &[],
        }
    }

    fn nav(&self, drawn: &[train::span::samples::DrawnNav]) -> train::span::batch::NavBatch {
        self.inputs().nav(&self.model, drawn, &self.device).unwrap()
    }
}

/// A mirrored row's batch is the plain row's in the mirror: its waypoints' `y` and `θ` negated,
/// its occupancy's y cells reversed, "left" and "right" swapped in its instruction and in the
/// goal restated from the negated lateral offset (`span::mirror` checks the frames' flip).
#[test]
fn a_mirrored_row_is_the_row_in_the_mirror() {
    use burn::prelude::*;
    use model::span_nav::nav_prefix;
    use train::span::mirror::mirror_words;
    use train::span::samples::{Augment, DrawnNav, batch_rng};

    let _guard = serial();
    let m = MicroInputs::new();
    let (corpus, tokenizer) = (&m.corpus, &m.tokenizer);
    let tasks = corpus.weighted_tasks(&Default::default()).unwrap();
    let plain =
        corpus.draw_nav(&tasks, &m.model.config.history, 6, &Augment::default(), &mut batch_rng(3, 0, 0));
    assert!(plain.iter().all(|d| !d.mirrored), "no coin at probability 0");
    let mirrored: Vec<_> = plain.iter().cloned().map(|d| DrawnNav { mirrored: true, ..d }).collect();
    let (a, b) = (m.nav(&plain), m.nav(&mirrored));
    let sign = Tensor::<1>::from_floats([1.0, -1.0, -1.0], &m.device).reshape([1, 1, 3]);
    let expected = a.trajectories.clone().mul(sign);
    assert_eq!(b.trajectories.into_data(), expected.into_data());
    let (oa, ob) = (a.occupancy.unwrap(), b.occupancy.unwrap());
    assert_eq!(oa.rows, ob.rows);
    assert!(oa.grids.clone().sum().into_scalar::<f32>() > 0.0);
    assert_eq!(ob.grids.into_data(), oa.grids.flip([3]).into_data());
    let mut swapped = 0;
    for (d, (ra, rb)) in plain.iter().zip(a.inputs.iter().zip(&b.inputs)) {
        let instruction = &corpus.episodes[d.row.episode].instruction;
        assert_eq!(rb.prefix, tokenizer.encode(&nav_prefix(&mirror_words(instruction))).unwrap());
        swapped += usize::from(ra.prefix != rb.prefix);
        let text = |ids: &[u32]| tokenizer.decode(ids, false).unwrap();
        assert_eq!(
            text(&rb.suffix),
            mirror_words(&text(&ra.suffix)),
            "the restated goal turns to the other side"
        );
        assert_eq!(ra.frames.len(), rb.frames.len());
    }
    assert!(swapped > 0, "some instruction names a side");
}

/// `stop_goal_redraw` touches only the stops of goal-conditioned episodes: their prompt restates a
/// goal drawn within the stop radius at any bearing and their label is "stay"; every other row's
/// batch is the plain row's.
#[test]
fn a_stop_goal_redraw_moves_the_goal_of_stops_only() {
    use model::span_nav::nav_suffix;
    use train::span::samples::{Augment, DrawnNav, batch_rng};

    let _guard = serial();
    let m = MicroInputs::new();
    let radius = 0.25;
    let tasks = m.corpus.weighted_tasks(&Default::default()).unwrap();
    let augment = Augment { stop_goal_redraw: 1.0, stop_radius: radius, ..Augment::default() };
    let drawn = m.corpus.draw_nav(&tasks, &m.model.config.history, 64, &augment, &mut batch_rng(5, 0, 0));
    let stops = drawn.iter().filter(|d| m.corpus.stops_near_goal(d.row, radius)).count();
    assert!(stops > 0 && stops < drawn.len(), "{stops} of {} rows are stops", drawn.len());
    let mut behind = 0;
    for d in &drawn {
        let episode = &m.corpus.episodes[d.row.episode];
        let last = episode.steps[d.row.step].trajectory.waypoints.last().unwrap();
        let stop = episode.task.is_goal_conditioned() && last.x.hypot(last.y) < radius;
        assert_eq!(d.stop_goal.is_some(), stop, "every stop of a goal-conditioned task, nothing else");
        if let Some([x, y]) = d.stop_goal {
            assert!(x.hypot(y) < radius);
            behind += usize::from(x < 0.0);
        }
    }
    assert!(behind > 0 && behind < stops, "{behind} of {stops} redrawn goals behind the robot");
    let plain: Vec<_> = drawn.iter().cloned().map(|d| DrawnNav { stop_goal: None, ..d }).collect();
    let host = |rows: &[DrawnNav]| m.inputs().host_nav(rows, 1, true).unwrap();
    let (a, b) = (host(&plain), host(&drawn));
    let waypoints = a.trajectories.len() / drawn.len();
    let (ta, tb) = (a.trajectories.chunks(waypoints), b.trajectories.chunks(waypoints));
    for (r, ((d, ta), tb)) in drawn.iter().zip(ta).zip(tb).enumerate() {
        assert_eq!(a.texts[r].0, b.texts[r].0);
        match d.stop_goal {
            Some(goal) => {
                assert!(tb.iter().all(|&v| v == 0.0), "row {r}: the label stays");
                assert_eq!(b.texts[r].1, m.tokenizer.encode(&nav_suffix(Some(goal))).unwrap());
            }
            None => assert_eq!((ta, &a.texts[r].1), (tb, &b.texts[r].1), "row {r}"),
        }
    }
    assert_eq!((a.pixels, a.occupancy), (b.pixels, b.occupancy));
}

#[test]
fn stage1_trains_on_an_imported_internnav_dataset() {
    use data::import::internnav::{InternNavConfig, export_dataset, import};
    let _guard = serial();
    let tmp = tempfile::tempdir().unwrap();
    // The micro world with a camera InternData-N1 could have (50 cm up, level, 90° across),
    // exported to InternNav's layout and imported back: VLN episodes, every step annotated from
    // depth, no QA.
    let mut world = data::generate::DataConfig::micro();
    world.indoor_scenes = 3;
    world.val_scenes = 1;
    world.test_scenes = 0;
    world.episodes_per_scene = 2;
    world.qa_per_episode = 0;
    world.pedestrians.indoor_chance = 0.0;
    world.cameras = vec![data::CameraSpec::from_hfov(
        "front",
        16,
        16,
        90f64.to_radians(),
        data::CameraMount { z: 0.5, ..Default::default() },
    )];
    let generated = tmp.path().join("generated");
    data::generate::generate(&world, &generated, &|_| {}).unwrap();
    let src = tmp.path().join("internnav");
    let exported = export_dataset(
        &generated,
        &src,
        &InternNavConfig { camera_height_cm: 50, camera_pitch_deg: 0, ..InternNavConfig::default() },
    )
    .unwrap();
    let val_scene = exported.iter().find(|e| e.split == "val").unwrap().scene_id.clone();
    let config = InternNavConfig {
        camera_height_cm: 50,
        camera_pitch_deg: 0,
        hfov_degrees: 90.0,
        width: 16,
        height: 16,
        grid: world.grid,
        val_scenes: vec![val_scene],
        ..InternNavConfig::default()
    };
    let imported = tmp.path().join("imported");
    let summary = import(&src, &imported, &config, false).unwrap();
    assert_eq!(summary.episodes, exported.len());
    let text = fs::read_to_string(write_config_for(tmp.path(), &imported, 5, "")).unwrap();
    let path = tmp.path().join("imported.toml");
    fs::write(&path, text.replace("qa_batch_size = 1", "qa_batch_size = 0")).unwrap();
    let out = tmp.path().join("s1");
    let report = run(&args(StageKind::One, Some(path), &out, None, Some(5), false)).unwrap();
    assert_eq!(report.steps, 5);
    assert!(report.val_act.is_finite() && report.val_latent.is_some_and(f64::is_finite), "{report:?}");
    assert!(out.join("report.json").exists());
}
