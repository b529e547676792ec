//! DAgger collection (`eval::dagger`): the recorded states are the ones the learner's closed
//! loop visits, each labelled with the privileged expert's plan and the simulator's occupancy
//! and frames, after every record of the source dataset.

mod common;

use std::path::Path;

use data::config::load_toml;
use data::dataset::{Dataset, DatasetSpec, DatasetWriter, EpisodeRecord, Generator, StepRecord, TaskKind};
use data::generate::{DataConfig, persons_at};
use data::planner::{Crowd, Outcome};
use data::world::{crop_occupancy, render};
use data::{Pose2, Trajectory, Waypoint};
use eval::closed_loop::{
    ClosedLoopConfig, EvalEpisode, GoStraight, PlanShape, Policy, Privileged, RunSpec, Sim, open_run,
    run_episodes, split_episodes, stops,
};
use eval::dagger::{MAX_CONTACT_STEPS, Round, collect, route_label};

fn setup() -> (ClosedLoopConfig, DataConfig) {
    let mut config: ClosedLoopConfig = load_toml(&common::root().join("configs/eval/tiny.toml")).unwrap();
    config.data = common::root().join(&config.data);
    let data: DataConfig = load_toml(&config.data).unwrap();
    (config, data)
}

fn shape(data: &DataConfig) -> PlanShape {
    PlanShape { waypoints: data.trajectory.waypoints, spacing: data.trajectory.spacing }
}

/// A one-episode dataset with `data`'s grid, cameras, waypoints and seed, its episode in scene
/// `somewhere` of the training split; `edit` may change both before the dataset is written to
/// `dir` and opened.
fn source(dir: &Path, data: &DataConfig, edit: impl FnOnce(&mut DatasetSpec, &mut EpisodeRecord)) -> Dataset {
    let mut spec = DatasetSpec {
        generator: Generator { name: "dagger-test".into(), seed: data.seed },
        grid: data.grid,
        cameras: data.cameras.clone(),
        trajectory_waypoints: data.trajectory.waypoints,
        splits: vec!["train".into(), "val".into(), "test".into()],
        samples_per_shard: 8,
    };
    let mut episode = EpisodeRecord {
        episode_id: "original".into(),
        scene_id: "somewhere".into(),
        split: "train".into(),
        task: TaskKind::PointGoal,
        instruction: "Go.".into(),
        goal: Some([1.0, 0.0]),
        steps: vec![],
    };
    edit(&mut spec, &mut episode);
    let mut writer = DatasetWriter::create(dir, spec).unwrap();
    let camera = &data.cameras[0];
    let frame = image::RgbImage::new(camera.width, camera.height);
    let waypoints = (1..=data.trajectory.waypoints).map(|m| Waypoint { x: m as f64, y: 0.0, theta: 0.0 });
    let step = StepRecord {
        time: 0.0,
        pose: Pose2::new(0.0, 0.0, 0.0),
        frames: vec![writer.write_frame("original", 0, 0, &frame).unwrap()],
        depth: vec![writer.write_depth("original", 0, 0, &vec![1.5; frame.len() / 3]).unwrap()],
        trajectory: Trajectory { waypoints: waypoints.collect() },
        occupancy: None,
        pedestrians: vec![],
    };
    episode.steps.push(step);
    writer.add_episode(&episode).unwrap();
    writer.finish().unwrap();
    Dataset::open(dir).unwrap()
}

/// Collects a round with the go-straight learner and `expert_share`, and checks it against the
/// benchmark's loop driven by `driver` (the policy the mixture amounts to): the same poses, each
/// labelled with the expert's plan, with the simulator's occupancy and frames.
fn check_round(expert_share: f64, driver: &mut dyn Policy) {
    let (config, data) = setup();
    let tmp = tempfile::tempdir().unwrap();
    let source = source(&tmp.path().join("source"), &data, |_, _| {});
    let scenes = split_episodes(&data, "train", Some(4), &config.success_distance);
    let mut learner = GoStraight::oracle(shape(&data));
    let out = tmp.path().join("aggregate");
    let (manifest, counts) = collect(
        &mut learner,
        &scenes,
        &data,
        &config,
        &Round { source: &source, number: 2, expert_share, out: &out },
        &|_| {},
    )
    .unwrap();

    let spec =
        RunSpec { policy: driver.name().into(), bundle: None, split: "train".into(), config: config.clone() };
    open_run(&tmp.path().join("loop"), &spec).unwrap();
    let driven = run_episodes(driver, &scenes, &data, &config, &tmp.path().join("loop"), &|_| {}).unwrap();

    let dataset = Dataset::open(&out).unwrap();
    let episodes: Vec<EpisodeRecord> = dataset.episodes().unwrap().map(Result::unwrap).collect();
    assert_eq!(episodes[0].episode_id, "original", "the source's records come first");
    assert_eq!(dataset.read_depth(&episodes[0].steps[0].depth[0], 0).unwrap()[0], 1.5, "with its depth");
    assert_eq!(manifest.counts.episodes as usize, 1 + counts.episodes);
    assert_eq!(manifest.counts.steps as usize, 1 + counts.steps);
    assert_eq!(counts.episodes, 4);
    let mut expert = Privileged::new(shape(&data), Privileged::lookahead_for(shape(&data), &data));
    let drawn = scenes.iter().flat_map(|s| s.episodes.iter().map(move |e| (s, e)));
    for ((dagger, (scene, episode)), run) in episodes[1..].iter().zip(drawn).zip(&driven) {
        assert_eq!(dagger.episode_id, format!("{}-dagger2", episode.episode_id));
        assert_eq!((&dagger.scene_id, dagger.split.as_str()), (&episode.scene_id, "train"));
        assert_eq!(
            (dagger.task, &dagger.instruction, dagger.goal),
            (episode.task, &episode.instruction, Some(episode.goal))
        );
        let path = &run.metrics_input.agent_path;
        assert!(dagger.steps.len() <= run.plans, "the loop ends no later than the benchmark's");
        for (k, step) in dagger.steps.iter().enumerate() {
            let [x, y] = path[k * data.record_every];
            assert!((step.pose.x - x).abs() < 1e-12 && (step.pose.y - y).abs() < 1e-12, "step {k}");
            assert_eq!(step.time, (k * data.record_every) as f64 * data.planner.controller.dt);
            let prepared = &scene.prepared;
            let persons: Vec<_> = step
                .pedestrians
                .iter()
                .map(|&[x, y, r]| data::world::Person {
                    position: [x, y],
                    radius: r,
                    height: data.pedestrians.height,
                })
                .collect();
            let truth = crop_occupancy(&prepared.world, &step.pose, &data.grid, &persons);
            assert_eq!(dataset.occupancy(step.occupancy.unwrap()).unwrap(), truth);
            let rendered = render(&prepared.world, &data.cameras[0], &step.pose, &persons);
            assert_eq!(dataset.load_frame(&step.frames[0], 0).unwrap(), rendered.rgb);
            // The depth frame as the dataset stores it: millimetres, no surface as +∞.
            let depth = dataset.read_depth(&step.depth[0], 0).unwrap();
            for (stored, drawn) in depth.iter().zip(&rendered.depth) {
                assert!(stored == drawn || (stored - drawn).abs() <= 5e-4, "{stored} against {drawn}");
            }
        }
        // The first state is the episode's start: its label is the expert's plan from there.
        let first = &dagger.steps[0];
        assert!(first.pose.distance(&episode.start) < 1e-12);
        let sim = Sim::new(&scene.prepared, &data, episode.start, episode.crowd.clone());
        expert.begin(episode, &scene.prepared).unwrap();
        let frames = [];
        let observation = sim.observation(&frames, episode.goal);
        // (JSON numbers read back within an ulp or two: serde_json's fast float parsing.)
        let label = expert.plan_run(&observation).unwrap().0;
        for (a, b) in first.trajectory.waypoints.iter().zip(&label.waypoints) {
            for (u, v) in [(a.x, b.x), (a.y, b.y), (a.theta, b.theta)] {
                assert!((u - v).abs() < 1e-12, "{:?} against the expert's {:?}", first.trajectory, label);
            }
        }
        assert_eq!(persons_at(&data, sim.crowd.obstacles()).len(), first.pedestrians.len());
    }
}

#[test]
fn dagger_records_the_learners_states_with_the_experts_labels() {
    let data = setup().1;
    check_round(0.0, &mut GoStraight::oracle(shape(&data)));
}

#[test]
fn with_the_experts_share_at_one_the_expert_drives() {
    let data = setup().1;
    check_round(1.0, &mut Privileged::new(shape(&data), Privileged::lookahead_for(shape(&data), &data)));
}

#[test]
fn a_source_from_another_world_is_refused_and_nothing_is_written() {
    let (config, data) = setup();
    let tmp = tempfile::tempdir().unwrap();
    let source = source(&tmp.path().join("source"), &data, |spec, _| spec.grid.x.max += 1.0);
    let scenes = split_episodes(&data, "train", Some(1), &config.success_distance);
    let mut learner = GoStraight::oracle(shape(&data));
    let out = tmp.path().join("aggregate");
    let e = collect(
        &mut learner,
        &scenes,
        &data,
        &config,
        &Round { source: &source, number: 1, expert_share: 0.0, out: &out },
        &|_| {},
    )
    .unwrap_err();
    let e = format!("{e:#}");
    assert!(e.contains("manifest.json") && e.contains("grid differs"), "{e}");
    assert!(!out.exists());

    let other_seed = self::source(&tmp.path().join("seed"), &data, |spec, _| spec.generator.seed += 1);
    let round = Round { source: &other_seed, number: 1, expert_share: 0.0, out: &out };
    let e = collect(&mut learner, &scenes, &data, &config, &round, &|_| {}).unwrap_err().to_string();
    assert!(e.contains("manifest.json") && e.contains("generated with seed 8"), "{e}");

    // The tiny config's first training scene, filed under the validation split.
    let scene = scenes[0].prepared.scene.id();
    let other_split = self::source(&tmp.path().join("split"), &data, |_, episode| {
        (episode.scene_id, episode.split) = (scene.clone(), "val".into());
    });
    let round = Round { source: &other_split, number: 1, expert_share: 0.0, out: &out };
    let e = collect(&mut learner, &scenes, &data, &config, &round, &|_| {}).unwrap_err().to_string();
    assert!(e.contains(&format!("scene {scene} is in split `val`")), "{e}");
    assert!(!out.exists());

    let source = self::source(&tmp.path().join("good"), &data, |_, _| {});
    let round = Round { source: &source, number: 1, expert_share: 1.5, out: &out };
    let e = collect(&mut learner, &scenes, &data, &config, &round, &|_| {}).unwrap_err().to_string();
    assert!(e.contains("[0, 1], got 1.5"), "{e}");
    assert!(!out.exists());
}

#[test]
fn span_nav_from_a_bundle_drives_a_dagger_round() {
    let (mut config, data) = setup();
    config.min_step_limit = 3;
    config.step_limit_factor = 0.01;
    let tmp = tempfile::tempdir().unwrap();
    let source = source(&tmp.path().join("source"), &data, |_, _| {});
    let scenes = split_episodes(&data, "train", Some(2), &config.success_distance);
    let bundle =
        common::bundle(data.grid, data.cameras[0].clone(), tmp.path(), &burn::prelude::Device::flex());
    let mut learner = eval::closed_loop::SpanNavPolicy::new(&bundle, data.grid).unwrap();
    let out = tmp.path().join("aggregate");
    let (_, counts) = collect(
        &mut learner,
        &scenes,
        &data,
        &config,
        &Round { source: &source, number: 1, expert_share: 0.0, out: &out },
        &|_| {},
    )
    .unwrap();
    assert!(counts.episodes >= 1 && counts.steps <= 2 * 3);
    let dataset = Dataset::open(&out).unwrap();
    for record in dataset.episodes().unwrap().skip(1) {
        let record = record.unwrap();
        assert!(record.episode_id.ends_with("-dagger1") && !record.steps.is_empty());
        assert!(record.steps.iter().all(|s| s.trajectory.first_non_finite().is_none()));
    }
}

/// Whether the expert's plan from the robot's pose is a stop short of the goal: no motion.
fn no_expert_motion(
    expert: &mut Privileged,
    sim: &Sim,
    episode: &EvalEpisode,
    config: &ClosedLoopConfig,
) -> bool {
    let (label, outcome) = expert.plan_run(&sim.observation(&[], episode.goal)).unwrap();
    stops(&label, None, config, episode, 1).unwrap() && outcome != Outcome::Reached
}

#[test]
fn against_a_wall_the_route_label_leads_away_where_the_expert_has_no_motion() {
    let (config, data) = setup();
    let scenes = split_episodes(&data, "train", Some(12), &config.success_distance);
    let mut straight = GoStraight::oracle(shape(&data));
    let mut expert = Privileged::new(shape(&data), Privileged::lookahead_for(shape(&data), &data));
    let mut checked = 0;
    for scene in &scenes {
        for episode in &scene.episodes {
            let prepared = &scene.prepared;
            expert.begin(episode, prepared).unwrap();
            straight.begin(episode, prepared).unwrap();
            let mut sim = Sim::new(prepared, &data, episode.start, episode.crowd.clone());
            // Straight at the goal until the body is pressed against something.
            for _ in 0..40 {
                let o = sim.observation(&[], episode.goal);
                let plan = straight.plan(&o).unwrap().trajectory;
                sim.follow(
                    &plan.to_world(&sim.pose),
                    data.record_every,
                    config.lookahead,
                    config.personal_space,
                );
                if sim.collisions > 0 {
                    break;
                }
            }
            if sim.collisions == 0 {
                continue;
            }
            if !no_expert_motion(&mut expert, &sim, episode, &config) {
                continue;
            }
            // Following the recovery labels (a turn in place first, where they lead behind) frees
            // the body within the steps DAgger records: the expert can plan from there again.
            let (pressed, collisions) = (sim.pose, sim.collisions);
            let mut freed = false;
            for _ in 0..MAX_CONTACT_STEPS {
                let route = route_label(&sim, &data, episode.goal).unwrap().expect("a route");
                assert!(!stops(&route, None, &config, episode, 1).unwrap(), "{route:?}");
                sim.follow(
                    &route.to_world(&sim.pose),
                    data.record_every,
                    config.lookahead,
                    config.personal_space,
                );
                if !no_expert_motion(&mut expert, &sim, episode, &config) {
                    freed = true;
                    break;
                }
            }
            let id = &episode.episode_id;
            let moved = sim.pose.distance(&pressed);
            assert!(freed && moved > 0.02, "{id}: freed {freed}, moved {moved}");
            assert_eq!(sim.collisions, collisions, "{id}: without a new contact");
            checked += 1;
        }
    }
    assert!(checked >= 2, "only {checked} episodes pressed the body against a wall");
}
