//! SPAN-Nav on a tiny Qwen3-VL and VQ-VAE: masking, student forcing on the KV cache, gradient
//! flow and freezing, every ablation variant, the QA path, the planner session and the export
//! bundle.

use burn::prelude::*;
use burn::tensor::Distribution;
use model::occ_vqvae::model::VqVaeConfig;
use model::qwen3vl::layers::to_host;
use model::qwen3vl::{InputError, Qwen3VlConfig, SaveError, Visual};
use model::span_nav::{
    Forcing, Freeze, MarkedFrame, NavInput, NavOutput, Occupancy, PlannerSession, QaInput, Robot, SpanNav,
    SpanNavConfig, SpatialMode, load_bundle, save_bundle,
};

const IMAGE: u32 = 60;

fn vlm() -> Qwen3VlConfig {
    let json = serde_json::json!({
        "image_token_id": IMAGE, "video_token_id": 61, "vision_start_token_id": 62, "vision_end_token_id": 63,
        "tie_word_embeddings": true,
        "text_config": {
            "vocab_size": 64, "hidden_size": 32, "intermediate_size": 48, "num_hidden_layers": 2,
            "num_attention_heads": 4, "num_key_value_heads": 2, "head_dim": 8, "rms_norm_eps": 1e-6,
            "rope_theta": 10000.0, "rope_scaling": {"mrope_section": [2, 1, 1], "mrope_interleaved": true}
        },
        "vision_config": {
            "depth": 2, "hidden_size": 16, "intermediate_size": 24, "num_heads": 2, "in_channels": 3,
            "patch_size": 4, "temporal_patch_size": 2, "spatial_merge_size": 2, "out_hidden_size": 32,
            "num_position_embeddings": 16, "deepstack_visual_indexes": [0]
        }
    });
    Qwen3VlConfig::from_json(&json).expect("a valid tiny config")
}

fn vqvae() -> VqVaeConfig {
    VqVaeConfig {
        height_slices: 4,
        grid: [16, 12],
        channels: 8,
        channel_mult: vec![1, 2],
        res_blocks: 1,
        latent_dim: 4,
        codes: 16,
        beta: 1.0,
    }
}

fn config() -> SpanNavConfig {
    let mut c = SpanNavConfig { views: 2, waypoints: 4, ..SpanNavConfig::default() };
    c.projector.width = 16;
    c.projector.heads = 2;
    c.action_head.hidden = 24;
    c.history.frames = 2;
    c
}

/// Two cameras (the config's views) and a grid of `vqvae()`'s cells.
fn robot() -> Robot {
    let camera = |name| data::CameraSpec::from_hfov(name, IMAGE, IMAGE, 1.5, data::CameraMount::default());
    let grid = data::GridSpec {
        x: data::AxisSpec::new(0.0, 1.6, 0.1),
        y: data::AxisSpec::new(-0.6, 0.6, 0.1),
        z: data::AxisSpec::new(0.0, 0.4, 0.1),
    };
    Robot { cameras: vec![camera("left"), camera("right")], grid }
}

fn build(config: &SpanNavConfig, device: &Device) -> SpanNav {
    SpanNav::new(config, &vlm(), &vqvae(), device)
}

/// `views` random 16 × 16 images (grid [1, 4, 4]: 16 patches, 2 × 2 merged tokens each).
fn images(views: usize, seed: f64, device: &Device) -> Visual {
    let patches = 16 * views;
    let values: Vec<f32> = (0..patches * 96).map(|i| ((i as f64 * 0.37 + seed).sin()) as f32).collect();
    Visual {
        pixel_values: Tensor::from_data(TensorData::new(values, [patches, 96]), device),
        grids: vec![[1, 4, 4]; views],
    }
}

/// Two rows of different prompt lengths: two history steps and the current step, two cameras.
fn inputs(model: &SpanNav, device: &Device) -> Vec<NavInput> {
    let prompts = [(vec![1, 2, 3, 4], vec![5]), (vec![7], vec![8, 9])];
    prompts
        .iter()
        .enumerate()
        .map(|(r, (prefix, suffix))| {
            let steps: Vec<Visual> = (0..3).map(|k| images(2, (r * 10 + k) as f64, device)).collect();
            let encoded = model.encode_frames(&steps.iter().collect::<Vec<_>>()).unwrap();
            let mut frames = Vec::new();
            for (k, step) in encoded.iter().enumerate() {
                for (view, tokens) in step.iter().enumerate() {
                    let age = 2 - k;
                    let tokens = if age > 0 { model.pool(tokens) } else { tokens.clone() };
                    frames.push(MarkedFrame { tokens, view, age });
                }
            }
            NavInput { prefix: prefix.clone(), frames, suffix: suffix.clone() }
        })
        .collect()
}

fn occupancy(rows: Vec<usize>, seed: u64, device: &Device) -> Occupancy {
    let n = rows.len();
    let values: Vec<f32> = (0..n * 4 * 16 * 12)
        .map(|i| if (i as u64 * 2654435761 + seed) % 7 < 2 { 1.0 } else { 0.0 })
        .collect();
    Occupancy { grids: Tensor::from_data(TensorData::new(values, [n, 4, 16, 12]), device), rows }
}

fn max_diff<const D: usize>(a: Tensor<D>, b: Tensor<D>) -> f32 {
    assert_eq!(a.dims(), b.dims(), "compared tensors of different shapes");
    to_host(a).iter().zip(to_host(b)).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max)
}

fn run(model: &SpanNav, forcing: Forcing, occ: Option<&Occupancy>, device: &Device) -> NavOutput {
    model.forward(&inputs(model, device), occ, forcing).unwrap()
}

#[test]
fn the_action_sees_the_spatial_input_and_the_spatial_query_does_not() {
    let device = Device::flex();
    let model = build(&config(), &device);
    let z = |scale: f64| Tensor::<4>::random([2, 4, 8, 6], Distribution::Normal(0.0, scale), &device);
    let a = run(&model, Forcing::Latent(Box::new(z(0.0))), None, &device);
    let b = run(&model, Forcing::Latent(Box::new(z(3.0))), None, &device);
    assert_eq!(a.trajectory.dims(), [2, 4, 3]);
    let d = max_diff(a.trajectory, b.trajectory);
    assert!(d > 1e-3, "the action query attends to the spatial input: {d}");
    assert!(max_diff(a.z_out.unwrap(), b.z_out.unwrap()) < 1e-6, "the spatial query cannot see it");
    assert!(max_diff(a.occupancy_logits.unwrap(), b.occupancy_logits.unwrap()) < 1e-6);
}

/// With `action_head.reads_latent` the head's input is `[E_act ; z_in]`: with the weights that
/// read `E_act` zeroed, the plan is the head applied to the latent alone, in a full forward on a
/// given latent and on the KV cache after predicting `z_out` alike.
#[test]
fn a_head_that_reads_the_latent_reads_z_in() {
    let device = Device::flex();
    let mut c = config();
    c.action_head.reads_latent = true;
    let mut model = build(&c, &device);
    let (hidden, latent) = (32, 4 * 8 * 6);
    let first = &mut model.action_head.layers[0];
    assert_eq!(first.weight.dims(), [hidden + latent, 24], "E_act and the latent");
    let keep = Tensor::<2>::ones([hidden + latent, 24], &device)
        .slice_assign([0..hidden, 0..24], Tensor::zeros([hidden, 24], &device));
    first.weight = first.weight.clone().map(|w| w.mul(keep));
    let head_on = |z: Tensor<4>| {
        model
            .action_head
            .forward(Tensor::zeros([2, hidden], &device), Some(z.reshape([2, latent])))
            .trajectory
    };
    let z = Tensor::<4>::random([2, 4, 8, 6], Distribution::Normal(0.0, 1.0), &device);
    let given = run(&model, Forcing::Latent(Box::new(z.clone())), None, &device);
    assert!(max_diff(given.trajectory, head_on(z)) < 1e-5);
    let student = run(&model, Forcing::Student, None, &device);
    assert!(max_diff(student.trajectory, head_on(student.z_out.unwrap())) < 1e-5);
}

#[test]
fn without_cot_the_action_cannot_see_the_spatial_query() {
    let device = Device::flex();
    let mut c = config();
    c.cot = false;
    let mut model = build(&c, &device);
    let a = run(&model, Forcing::Student, None, &device);
    let spatial = model.spatial.as_mut().unwrap();
    spatial.queries = spatial.queries.clone().map(|q| q.add_scalar(0.5));
    let b = run(&model, Forcing::Student, None, &device);
    assert!(max_diff(a.trajectory, b.trajectory) < 1e-6, "the action is blind to the spatial tokens");
    assert!(max_diff(a.z_out.unwrap(), b.z_out.unwrap()) > 1e-4, "the spatial prediction depends on them");
}

#[test]
fn student_forcing_on_the_kv_cache_equals_a_full_forward() {
    let device = Device::flex();
    for spatial in [SpatialMode::Continuous, SpatialMode::Discrete] {
        let mut c = config();
        c.spatial = spatial;
        c.spatial_tokens = 4;
        c.action_head.stop = true;
        let model = build(&c, &device);
        let student = run(&model, Forcing::Student, None, &device);
        let z_out = student.z_out.clone().unwrap();
        let z_in = match spatial {
            SpatialMode::Continuous => z_out,
            SpatialMode::Discrete => model.spatial.as_ref().unwrap().occ.quantize(z_out).z_q,
        };
        let full = run(&model, Forcing::Latent(Box::new(z_in)), None, &device);
        let d = max_diff(student.trajectory, full.trajectory);
        assert!(d < 1e-5, "{spatial:?}: cached continuation vs full forward differ by {d}");
        let d = max_diff(student.stop_logits.unwrap(), full.stop_logits.unwrap());
        assert!(d < 1e-5, "{spatial:?}: the stop logits differ by {d}");
        assert!(max_diff(student.z_out.unwrap(), full.z_out.unwrap()) < 1e-6);
    }
}

/// Sum of |gradient| of a parameter, `None` when it got none.
fn grad_mass<const D: usize>(
    p: &burn::module::Param<Tensor<D>>,
    grads: &burn::tensor::Gradients,
) -> Option<f32> {
    p.val().grad(grads).map(|g| g.abs().sum().into_scalar::<f32>())
}

fn nav_loss(out: &NavOutput) -> Tensor<1> {
    let mut loss = out.trajectory.clone().powi_scalar(2).mean();
    if let Some(logits) = &out.occupancy_logits {
        loss = loss + burn::tensor::activation::sigmoid(logits.clone()).mean();
    }
    if let (Some(z), Some(t)) = (&out.z_out, &out.z_target) {
        loss = loss + (z.clone() - t.clone()).powi_scalar(2).mean();
    }
    if let Some(vq) = &out.vq_loss {
        loss = loss + vq.clone();
    }
    loss
}

#[test]
fn gradients_reach_every_trained_part_and_frozen_parts_get_none() {
    let device = Device::flex().autodiff();
    let model = build(&config(), &device);
    let check = |model: &SpanNav, frozen: bool| {
        let occ = occupancy(vec![0, 1], 3, &device);
        let out = run(model, Forcing::Student, Some(&occ), &device);
        let qa = model
            .qa_forward(&[QaInput {
                question: vec![1, 2],
                frames: model.encode_frames(&[&images(1, 5.0, &device)]).unwrap().remove(0),
                suffix: vec![5],
                answer: vec![3, 4],
            }])
            .unwrap();
        let grads = (nav_loss(&out) + qa.logits.mean()).backward();
        let s = model.spatial.as_ref().unwrap();
        for (name, mass) in [
            ("o2h", grad_mass(&s.o2h.cell_proj.weight, &grads)),
            ("h2o", grad_mass(&s.h2o.out_proj.weight, &grads)),
            ("spatial queries", grad_mass(&s.queries, &grads)),
            ("action head", grad_mass(&model.action_head.layers[0].weight, &grads)),
            ("action query", grad_mass(&model.action_query, &grads)),
            ("view embedding", grad_mass(&model.view_embed, &grads)),
            ("time embedding", grad_mass(&model.time_embed, &grads)),
        ] {
            assert!(mass.is_some_and(|m| m > 0.0), "{name} gets a gradient");
        }
        let llm = grad_mass(&model.vlm.model.language_model.layers[0].self_attn.q_proj.weight, &grads);
        let vision = grad_mass(&model.vlm.model.visual.blocks[0].attn.qkv.weight, &grads);
        let decoder = s.occ.decoder.out_weight().grad(&grads).map(|g| g.abs().sum().into_scalar::<f32>());
        if frozen {
            assert_eq!((llm, vision, decoder), (None, None, None), "frozen parts get no gradient");
        } else {
            for (name, mass) in [("LLM", llm), ("vision", vision), ("VQ decoder", decoder)] {
                assert!(mass.is_some_and(|m| m > 0.0), "{name} gets a gradient");
            }
        }
    };
    check(&model, false);
    let frozen = model.freeze(Freeze { vision: true, llm: true, vq_encoder: true, vq_decoder: true });
    check(&frozen, true);
}

#[test]
fn every_ablation_variant_runs_forward_and_backward() {
    let device = Device::flex().autodiff();
    let mut variants: Vec<(&str, SpanNavConfig)> = Vec::new();
    let base = config();
    variants.push(("full", base.clone()));
    variants.push(("discrete", SpanNavConfig { spatial: SpatialMode::Discrete, ..base.clone() }));
    variants.push(("w/o occupancy", SpanNavConfig { occupancy: false, ..base.clone() }));
    variants.push(("w/o cot", SpanNavConfig { cot: false, ..base.clone() }));
    let mut skip = base.clone();
    skip.action_head.reads_latent = true;
    variants.push(("head reads the latent", skip));
    for n in [4, 16, 150] {
        variants.push(("N tokens", SpanNavConfig { spatial_tokens: n, ..base.clone() }));
    }
    for (name, c) in variants {
        let model = build(&c, &device);
        for forcing in [Forcing::Teacher, Forcing::Student] {
            let occ = occupancy(vec![0, 1], 4, &device);
            let out = run(&model, forcing.clone(), Some(&occ), &device);
            assert_eq!(out.trajectory.dims(), [2, 4, 3], "{name}");
            assert_eq!(out.occupancy_logits.is_some(), c.occupancy, "{name}");
            assert_eq!(out.vq_loss.is_some(), c.spatial == SpatialMode::Discrete, "{name}");
            let grads = nav_loss(&out).backward();
            let head = grad_mass(&model.action_head.layers[0].weight, &grads);
            assert!(
                head.is_some_and(|m| m > 0.0 && m.is_finite()),
                "{name} {forcing:?}: action head gradient"
            );
        }
    }
}

#[test]
fn qa_answers_see_the_image() {
    let device = Device::flex();
    let model = build(&config(), &device);
    let qa = |seed: f64| {
        let frames = model.encode_frames(&[&images(1, seed, &device)]).unwrap().remove(0);
        model
            .qa_forward(&[QaInput { question: vec![1, 2, 3], frames, suffix: vec![6], answer: vec![4, 5] }])
            .unwrap()
    };
    let (a, b) = (qa(0.0), qa(1.0));
    assert_eq!(a.logits.dims(), [2, 64]);
    assert_eq!(a.targets, vec![4, 5]);
    assert!(max_diff(a.logits, b.logits) > 1e-5, "answer logits depend on the image");
}

#[test]
fn the_planner_session_keeps_history_and_replays_deterministically() {
    let device = Device::flex();
    let model = build(&config(), &device);
    let episode = |seed: u64| {
        let mut session = PlannerSession::new(&model, vec![1, 2], seed);
        let plans: Vec<_> =
            (0..4).map(|k| session.step(&images(2, k as f64, &device), &[3]).unwrap()).collect();
        assert_eq!(session.steps(), 4);
        plans
    };
    let (a, b) = (episode(9), episode(9));
    for (pa, pb) in a.iter().zip(&b) {
        assert_eq!(pa.trajectory, pb.trajectory);
        assert_eq!(pa.trajectory.len(), 4);
        assert_eq!(pa.occupancy_logits.as_ref().unwrap().dims(), [4, 16, 12]);
        assert_eq!(pa.stop_probability, None, "the paper's head has no stop output");
    }
    // The history matters: the same last frame after different histories plans differently.
    let mut other = PlannerSession::new(&model, vec![1, 2], 9);
    for k in [7, 8, 2] {
        other.step(&images(2, k as f64, &device), &[3]).unwrap();
    }
    let last = other.step(&images(2, 3.0, &device), &[3]).unwrap();
    assert_ne!(last.trajectory, a[3].trajectory);
    // So does the step's suffix (where a goal-conditioned task restates its goal).
    let mut restated = PlannerSession::new(&model, vec![1, 2], 9);
    let plans: Vec<_> =
        (0..4).map(|k| restated.step(&images(2, k as f64, &device), &[3, 5]).unwrap()).collect();
    assert_eq!(plans[0].trajectory.len(), 4);
    assert_ne!(plans[3].trajectory, a[3].trajectory);
    // A head with a stop output gives the probability that the plan is a stop: the sigmoid of
    // the forward's logit for the same input.
    let mut c = config();
    c.action_head.stop = true;
    let stopping = build(&c, &device);
    let plan = PlannerSession::new(&stopping, vec![1, 2], 9).step(&images(2, 0.0, &device), &[3]).unwrap();
    let views = stopping.encode_frames(&[&images(2, 0.0, &device)]).unwrap().remove(0);
    let frames =
        views.into_iter().enumerate().map(|(view, tokens)| MarkedFrame { tokens, view, age: 0 }).collect();
    let input = NavInput { prefix: vec![1, 2], frames, suffix: vec![3] };
    let logit = to_host(stopping.forward(&[input], None, Forcing::Student).unwrap().stop_logits.unwrap())[0];
    let p = plan.stop_probability.expect("a stop output");
    assert!((p - 1.0 / (1.0 + (-logit).exp())).abs() < 1e-6, "{p} against the logit {logit}");
    let err = PlannerSession::new(&model, vec![1], 0).step(&images(1, 0.0, &device), &[]).unwrap_err();
    assert!(err.message().contains("one image per camera"), "{err}");
}

#[test]
fn bad_inputs_are_errors() {
    let device = Device::flex();
    let model = build(&config(), &device);
    let err = model.forward(&inputs(&model, &device), None, Forcing::Teacher).unwrap_err();
    assert!(err.message().contains("teacher forcing needs"), "{err}");
    let err =
        model.forward(&inputs(&model, &device), Some(&occupancy(vec![1, 0], 0, &device)), Forcing::Student);
    assert!(err.unwrap_err().message().contains("increasing"));
    let mut bad = inputs(&model, &device);
    bad[0].frames[0].view = 5;
    assert!(model.forward(&bad, None, Forcing::Student).unwrap_err().message().contains("camera 5"));
    let mut bad = inputs(&model, &device);
    bad[1].prefix.push(64);
    assert!(model.forward(&bad, None, Forcing::Student).unwrap_err().message().contains("vocabulary"));
    let wrong = Tensor::<4>::random([2, 4, 3, 3], Distribution::Default, &device);
    let err = model.forward(&inputs(&model, &device), None, Forcing::Latent(Box::new(wrong))).unwrap_err();
    assert!(matches!(&err, InputError::Navigation(m) if m.contains("z_in")), "{err:?}");
}

/// A bundle is a function of the model: two saves of one model are byte-equal file by file, and
/// the loaded model plans as the saved one, its stop output included.
#[test]
fn a_bundle_is_byte_equal_across_saves_and_loads_back_the_same_planner() {
    let device = Device::flex();
    let mut c = config();
    c.action_head.stop = true;
    let model = build(&c, &device);
    let tmp = tempfile::tempdir().unwrap();
    let tokenizer = tmp.path().join("tokenizer.json");
    let specials = [("<|im_start|>", 1), ("<|im_end|>", 2), ("<|vision_start|>", 3), ("<|vision_end|>", 4)];
    std::fs::write(&tokenizer, model::qwen3vl::tokenizer::word_level_json(&specials, &["go"])).unwrap();
    let dirs: Vec<_> = (0..3).map(|k| tmp.path().join(format!("bundle-{k}"))).collect();
    for dir in &dirs {
        save_bundle(&model, &vqvae(), &robot(), &tokenizer, dir).unwrap();
    }
    let mut names: Vec<_> = std::fs::read_dir(&dirs[0]).unwrap().map(|e| e.unwrap().file_name()).collect();
    names.sort();
    assert_eq!(names.len(), 5, "{names:?}");
    for name in &names {
        let bytes: Vec<Vec<u8>> = dirs.iter().map(|d| std::fs::read(d.join(name)).unwrap()).collect();
        assert!(bytes.iter().all(|b| *b == bytes[0]), "{name:?} differs between saves");
    }
    // A bundle directory that cannot be made is a write error naming it.
    let err = save_bundle(&model, &vqvae(), &robot(), &tokenizer, &tokenizer.join("bundle")).unwrap_err();
    assert!(matches!(err, SaveError::Io { .. }) && err.to_string().contains("tokenizer.json"), "{err}");
    let loaded = load_bundle(&dirs[0], &device).unwrap();
    let plan =
        |m: &SpanNav| PlannerSession::new(m, vec![1, 2], 9).step(&images(2, 0.0, &device), &[3]).unwrap();
    let (a, b) = (plan(&model), plan(&loaded.model));
    assert_eq!(a.trajectory, b.trajectory);
    assert_eq!(a.stop_probability, b.stop_probability);
    assert!(a.stop_probability.is_some());
    assert_eq!(loaded.config.robot, Some(robot()));
    // A robot that does not fit the model is refused at load, naming the key.
    let config_file = dirs[1].join(model::span_nav::bundle::SPAN_CONFIG);
    let text = std::fs::read_to_string(&config_file).unwrap();
    let mut json: serde_json::Value = serde_json::from_str(&text).unwrap();
    json["robot"]["cameras"].as_array_mut().unwrap().pop();
    std::fs::write(&config_file, json.to_string()).unwrap();
    let err = load_bundle(&dirs[1], &device).err().unwrap().to_string();
    assert!(err.contains("robot.cameras") && err.contains("2 views"), "{err}");
    json["robot"] = serde_json::Value::Null;
    std::fs::write(&config_file, json.to_string()).unwrap();
    assert_eq!(load_bundle(&dirs[1], &device).unwrap().config.robot, None, "older bundles load");
}
