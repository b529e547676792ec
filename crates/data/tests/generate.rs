//! `data generate` end to end on a small config: determinism, validity, splits by scene, ground
//! truth that is collision-free by an independent check, and depth that is the renderer's.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

use data::dataset::{Dataset, EpisodeRecord, TaskKind, validate};
use data::generate::{
    DataConfig, SceneRef, draw_episodes, generate, persons_at, prepare_scene, scene_world, split_of,
};
use data::world::{render, traversability_map};
use data::{CameraMount, CameraSpec, OccupancyGrid, Pose2};

mod common;

fn small(seed: u64) -> DataConfig {
    let mut config = DataConfig {
        seed,
        indoor_scenes: 3,
        urban_scenes: 3,
        episodes_per_scene: 2,
        ..DataConfig::default()
    };
    config.indoor.width = 7.0;
    config.indoor.depth = 6.0;
    config.urban.width = 20.0;
    config.urban.depth = 18.0;
    config.pedestrians.urban_count = 2;
    config.pedestrians.indoor_chance = 0.5;
    config.cameras =
        vec![CameraSpec::from_hfov("front", 32, 32, 1.5, CameraMount { z: 0.5, ..Default::default() })];
    config
}

fn files(dir: &Path) -> BTreeMap<String, Vec<u8>> {
    let mut out = BTreeMap::new();
    let mut stack = vec![dir.to_owned()];
    while let Some(d) = stack.pop() {
        for entry in std::fs::read_dir(&d).unwrap() {
            let path = entry.unwrap().path();
            if path.is_dir() {
                stack.push(path);
            } else {
                let name = path.strip_prefix(dir).unwrap().to_string_lossy().into_owned();
                out.insert(name, std::fs::read(&path).unwrap());
            }
        }
    }
    out
}

#[test]
fn the_same_seed_gives_the_same_bytes_and_another_seed_another_dataset() {
    let tmp = tempfile::tempdir().unwrap();
    let (a, b, c) = (tmp.path().join("a"), tmp.path().join("b"), tmp.path().join("c"));
    generate(&small(3), &a, &|_| {}).unwrap();
    generate(&small(3), &b, &|_| {}).unwrap();
    generate(&small(4), &c, &|_| {}).unwrap();
    let (fa, fb) = (files(&a), files(&b));
    assert_eq!(fa.keys().collect::<Vec<_>>(), fb.keys().collect::<Vec<_>>());
    for (name, bytes) in &fa {
        assert!(bytes == &fb[name], "{name} differs between two runs of the same config");
    }
    assert_ne!(fa["episodes.jsonl"], files(&c)["episodes.jsonl"]);
}

/// More test scenes at the end of each family (what `configs/data/small.toml` relies on) leave
/// every training and validation episode, and the old test scenes' ones, as they were: the same
/// records, frames, QA and occupancy grids (only the grids' sample indices move).
#[test]
fn test_scenes_added_at_the_end_change_no_other_episode() {
    let tmp = tempfile::tempdir().unwrap();
    let (a, b) = (tmp.path().join("a"), tmp.path().join("b"));
    let base = small(3);
    let more = DataConfig {
        indoor_scenes: base.indoor_scenes + 1,
        urban_scenes: base.urban_scenes + 1,
        test_scenes: base.test_scenes + 1,
        ..base.clone()
    };
    generate(&base, &a, &|_| {}).unwrap();
    generate(&more, &b, &|_| {}).unwrap();
    let (fa, fb) = (files(&a), files(&b));
    for (name, bytes) in
        fa.iter().filter(|(name, _)| name.starts_with("frames/") || name.starts_with("depth/"))
    {
        assert!(fb.get(name) == Some(bytes), "{name} changed");
    }
    let qa: BTreeSet<&[u8]> = fb["qa.jsonl"].split(|&c| c == b'\n').collect();
    assert!(fa["qa.jsonl"].split(|&c| c == b'\n').all(|line| qa.contains(line)), "a QA record changed");
    // Each episode with its grids in place of their sample indices.
    let resolved = |dir: &Path| -> BTreeMap<String, (EpisodeRecord, Vec<Option<OccupancyGrid>>)> {
        let dataset = Dataset::open(dir).unwrap();
        let episodes = dataset.episodes().unwrap().map(Result::unwrap);
        episodes
            .map(|mut e| {
                let grids =
                    e.steps.iter_mut().map(|s| s.occupancy.take().map(|i| dataset.occupancy(i).unwrap()));
                let grids = grids.collect();
                (e.episode_id.clone(), (e, grids))
            })
            .collect()
    };
    let (ea, eb) = (resolved(&a), resolved(&b));
    for (id, episode) in &ea {
        assert!(eb.get(id) == Some(episode), "episode {id} changed");
    }
    let added: Vec<_> = eb.iter().filter(|(id, _)| !ea.contains_key(*id)).collect();
    assert!(
        !added.is_empty() && added.iter().all(|(_, (e, _))| e.split == "test"),
        "only test episodes are added"
    );
}

#[test]
fn generated_data_is_valid_split_by_scene_and_collision_free() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("ds");
    let config = small(5);
    let mut calls = Vec::new();
    let progress = std::sync::Mutex::new(&mut calls);
    let manifest = generate(&config, &dir, &|n| progress.lock().unwrap().push(n)).unwrap();
    assert_eq!(calls, vec![1, 2, 3, 4, 5, 6], "progress after each scene");
    assert!(validate(&dir).is_empty(), "{:?}", validate(&dir));
    assert!(manifest.counts.episodes >= 4, "most episodes find a reachable goal");
    assert!(manifest.counts.qa > 0);
    // Format version 2: every step has every camera's depth.
    assert_eq!(manifest.version, 2);
    assert_eq!(manifest.counts.depth, manifest.counts.steps * config.cameras.len() as u64);
    let dataset = Dataset::open(&dir).unwrap();
    let episodes: Vec<_> = dataset.episodes().unwrap().map(Result::unwrap).collect();
    assert!(episodes.iter().flat_map(|e| &e.steps).all(|s| s.depth.len() == config.cameras.len()));
    let indoor = episodes.iter().find(|e| e.scene_id.starts_with("indoor")).unwrap();
    let urban = episodes
        .iter()
        .find(|e| e.scene_id.starts_with("urban") && e.steps.iter().any(|s| !s.pedestrians.is_empty()))
        .expect("an urban episode among pedestrians");
    for episode in [indoor, urban] {
        check_depth_is_rendered(&config, &dataset, episode);
    }
    // Splits are by scene, in the configured order.
    let mut scene_splits: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    for e in &episodes {
        scene_splits.entry(e.scene_id.clone()).or_default().insert(e.split.clone());
    }
    for (scene, splits) in &scene_splits {
        let scene_ref = SceneRef::parse(scene).unwrap();
        assert_eq!(splits.iter().collect::<Vec<_>>(), vec![split_of(&config, scene_ref)], "scene {scene}");
    }
    let kinds: BTreeSet<_> = episodes.iter().map(|e| format!("{:?}", e.task)).collect();
    assert_eq!(kinds.len(), 3, "point-goal, VLN and urban episodes: {kinds:?}");
    // Independent collision check: the footprint rectangle at every recorded pose and at every
    // ground-truth waypoint, sampled densely, never enters an occupied traversability cell, and
    // keeps clear of the pedestrians recorded at that step.
    let (length, width) = (config.planner.robot.length, config.planner.robot.width);
    for e in &episodes {
        let trav = traversability_map(
            &scene_world(&config, SceneRef::parse(&e.scene_id).unwrap()),
            config.planner.z_limit,
        );
        let hits = |pose: &Pose2| {
            let n = 12;
            (0..=n).any(|i| {
                (0..=n).any(|j| {
                    let bx = -length / 2.0 + length * i as f64 / n as f64;
                    let by = -width / 2.0 + width * j as f64 / n as f64;
                    trav.at(pose.transform_point([bx, by])).unwrap_or(true)
                })
            })
        };
        for (s, step) in e.steps.iter().enumerate() {
            assert!(!hits(&step.pose), "{} step {s}: the robot overlaps an obstacle", e.episode_id);
            for w in step.trajectory.to_world(&step.pose) {
                assert!(!hits(&w), "{} step {s}: a ground-truth waypoint overlaps an obstacle", e.episode_id);
            }
            for &[px, py, r] in &step.pedestrians {
                let [bx, by] = step.pose.inverse_transform_point([px, py]);
                let gap = ((bx.abs() - length / 2.0).max(0.0)).hypot((by.abs() - width / 2.0).max(0.0)) - r;
                assert!(
                    gap >= config.planner.controller.dynamic_margin - 1e-6,
                    "{} step {s}: {gap} m from a pedestrian",
                    e.episode_id
                );
            }
            assert_eq!(step.trajectory.len(), config.trajectory.waypoints);
            assert!(step.occupancy.is_some());
        }
        assert!(!e.instruction.is_empty());
        if e.task == TaskKind::PointGoal {
            assert!(e.instruction.contains(" m") || e.instruction.contains("metres"));
        }
        // The episode ends at its goal, with a stop: the last step's waypoints are where it stands.
        let last = e.steps.last().unwrap();
        let goal = e.goal.unwrap();
        assert!(
            (last.pose.x - goal[0]).hypot(last.pose.y - goal[1])
                <= config.planner.episode.goal_tolerance + 1e-6
        );
        for w in &last.trajectory.waypoints {
            assert!(w.x.hypot(w.y) < 1e-9, "{}: the last step's label is a stop: {w:?}", e.episode_id);
        }
    }
    // Occupancy labels come back and are not empty.
    let sample = episodes[0].steps[0].occupancy.unwrap();
    assert!(dataset.occupancy(sample).unwrap().count() > 0);
}

/// Every step's stored depth is what the renderer sees from the step's pose (as the planner ran
/// it, not as JSON rounds it) with the pedestrians of that moment: within half a millimetre
/// (plus f32 rounding), and `INFINITY` where nothing is hit.
fn check_depth_is_rendered(config: &DataConfig, dataset: &Dataset, episode: &EpisodeRecord) {
    let prepared = prepare_scene(config, SceneRef::parse(&episode.scene_id).unwrap());
    let index: usize = episode.episode_id.rsplit_once("-e").unwrap().1.parse().unwrap();
    let (drawn, _) = &draw_episodes(config, &prepared)[index];
    let dt = config.planner.controller.dt;
    for (s, step) in episode.steps.iter().enumerate() {
        let i = (step.time / dt).round() as usize;
        let pose = drawn.run.poses[i];
        assert!((pose.x - step.pose.x).abs() < 1e-9 && (pose.y - step.pose.y).abs() < 1e-9, "step {s}");
        let persons = persons_at(config, &drawn.run.obstacles[i]);
        assert_eq!(persons.len(), step.pedestrians.len());
        for (c, camera) in config.cameras.iter().enumerate() {
            let expected = render(&prepared.world, camera, &pose, &persons).depth;
            let read = dataset.read_depth(&step.depth[c], c).unwrap();
            assert_eq!(read.len(), expected.len());
            assert!(expected.iter().any(|d| d.is_finite()), "{} step {s} sees something", episode.episode_id);
            for (p, (&r, &e)) in read.iter().zip(&expected).enumerate() {
                let close = if e.is_infinite() { r == e } else { (r - e).abs() <= 0.5e-3 + 1e-5 };
                assert!(
                    close,
                    "{} step {s} camera {c} pixel {p}: read {r} m, rendered {e} m",
                    episode.episode_id
                );
            }
        }
    }
}

#[test]
fn bad_data_configs_are_named_errors() {
    let tmp = tempfile::tempdir().unwrap();
    let path = tmp.path().join("bad.toml");
    std::fs::write(&path, "indoor_scenes = 2\nval_scenes = 1\ntest_scenes = 1\n").unwrap();
    let err = data::config::load_toml::<DataConfig>(&path).unwrap_err().to_string();
    assert!(err.contains("bad.toml") && err.contains("test_scenes"), "{err}");
    std::fs::write(&path, "[indoor]\nwidht = 3.0\n").unwrap();
    let err = data::config::load_toml::<DataConfig>(&path).unwrap_err().to_string();
    assert!(err.contains("unknown field `widht`"), "{err}");
    for name in ["tiny.toml", "small.toml", "standard.toml"] {
        let path = common::repo().join("configs/data").join(name);
        data::config::load_toml::<DataConfig>(&path).unwrap();
    }
}

#[test]
fn the_command_line_generates_validates_and_shows() {
    let tmp = tempfile::tempdir().unwrap();
    let config = tmp.path().join("mini.toml");
    std::fs::write(
        &config,
        "indoor_scenes = 3\nurban_scenes = 0\nepisodes_per_scene = 1\n[indoor]\nwidth = 6.0\ndepth = 5.0\n\
         [[cameras]]\nname = \"front\"\nwidth = 24\nheight = 24\nfx = 12.0\nfy = 12.0\ncx = 12.0\ncy = 12.0\n\
         mount = { x = 0.0, y = 0.0, z = 0.5, yaw = 0.0, pitch = 0.0 }\n",
    )
    .unwrap();
    let bin = env!("CARGO_BIN_EXE_data");
    let out = tmp.path().join("ds");
    let run = |args: &[&std::ffi::OsStr]| std::process::Command::new(bin).args(args).output().unwrap();
    let generated = run(&[
        "generate".as_ref(),
        "--config".as_ref(),
        config.as_os_str(),
        "--out".as_ref(),
        out.as_os_str(),
    ]);
    assert!(generated.status.success(), "{}", String::from_utf8_lossy(&generated.stderr));
    assert!(String::from_utf8_lossy(&generated.stdout).contains("episodes"));
    assert!(run(&["validate".as_ref(), out.as_os_str()]).status.success());
    let sheet = tmp.path().join("sheet.png");
    let shown = run(&["show".as_ref(), out.as_os_str(), "--out".as_ref(), sheet.as_os_str()]);
    assert!(shown.status.success(), "{}", String::from_utf8_lossy(&shown.stderr));
    assert_eq!(image::image_dimensions(&sheet).unwrap(), (128 * 8, 128 * 3 + 8));
    // Generating over an existing dataset is refused and leaves it untouched.
    let again = run(&[
        "generate".as_ref(),
        "--config".as_ref(),
        config.as_os_str(),
        "--out".as_ref(),
        out.as_os_str(),
    ]);
    assert!(!again.status.success() && String::from_utf8_lossy(&again.stderr).contains("already exists"));
    assert!(run(&["validate".as_ref(), out.as_os_str()]).status.success());
    // A config with an unknown key stops before anything is written.
    std::fs::write(&config, "scenes = 3\n").unwrap();
    let other = tmp.path().join("other");
    let bad = run(&[
        "generate".as_ref(),
        "--config".as_ref(),
        config.as_os_str(),
        "--out".as_ref(),
        other.as_os_str(),
    ]);
    assert!(!bad.status.success() && String::from_utf8_lossy(&bad.stderr).contains("unknown field `scenes`"));
    assert!(!other.exists());
}
