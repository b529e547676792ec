//! `data generate`: procedural scenes, planner-driven episodes, rendered frames, occupancy
//! labels, ground-truth trajectories, instructions and QA, written as a dataset (format v1).
//!
//! Scenes are simulated in parallel and written in scene order, so the same config gives the
//! same bytes. Splits are by scene: the test scenes are never seen in training.

mod config;
mod language;

use std::path::Path;

use image::RgbImage;
use rayon::prelude::*;

pub use config::{DataConfig, PedestrianConfig, TaskMix, TrajectoryConfig};
pub use language::{
    image_qa, objects_passed, pointgoal_instruction, room_at, video_qa, visible_objects, vln_instruction,
};

use crate::dataset::{
    DatasetError, DatasetSpec, DatasetWriter, EpisodeRecord, Generator, Manifest, QaKind, QaRecord,
    StepRecord, TaskKind,
};
use crate::occupancy::OccupancyGrid;
use crate::planner::{
    Knowledge, Outcome, PlannerMap, Walker, Walkers, segment_min_distance, segment_point_distance,
};
use crate::pose::Pose2;
use crate::rng::Rng;
use crate::trajectory::Trajectory;
use crate::world::{Person, VoxelWorld, crop_occupancy, generate_indoor, render, traversability_map};

/// Name written into the manifest's `generator`.
pub const GENERATOR_NAME: &str = "span-nav data generate";

/// Attempts at drawing a start and goal the planner reaches, per episode.
const ATTEMPTS: usize = 12;

/// One recorded step before it is written.
struct SimStep {
    time: f64,
    pose: Pose2,
    pedestrians: Vec<[f64; 3]>,
    frames: Vec<RgbImage>,
    trajectory: Trajectory,
    occupancy: Option<OccupancyGrid>,
}

/// A QA sample before it is written: the recorded steps (of its episode) whose first-camera
/// frames it shows.
struct SimQa {
    kind: QaKind,
    question: String,
    answer: String,
    steps: Vec<usize>,
}

struct SimEpisode {
    task: TaskKind,
    instruction: String,
    goal: [f64; 2],
    steps: Vec<SimStep>,
    qa: Vec<SimQa>,
}

struct SimScene {
    index: usize,
    episodes: Vec<SimEpisode>,
}

/// The split of scene `index`: the last `test_scenes` are test, the `val_scenes` before them
/// validation, the rest training.
pub fn split_of(config: &DataConfig, index: usize) -> &'static str {
    let n = config.indoor_scenes;
    if index >= n - config.test_scenes {
        "test"
    } else if index >= n - config.test_scenes - config.val_scenes {
        "val"
    } else {
        "train"
    }
}

/// The seed of scene `index`'s world and roadmap.
pub fn scene_seed(config: &DataConfig, index: usize) -> u64 {
    Rng::new(config.seed).fork(index as u64).next_u64()
}

/// Builds scene `index`'s world (what `generate` uses, for tools that need the map).
pub fn scene_world(config: &DataConfig, index: usize) -> VoxelWorld {
    generate_indoor(&config.indoor, scene_seed(config, index))
}

/// Generates the dataset into `out` (which must not exist). `progress` is called after each
/// scene is written with the number written so far.
pub fn generate(
    config: &DataConfig,
    out: &Path,
    progress: &(dyn Fn(usize) + Sync),
) -> Result<Manifest, DatasetError> {
    let spec = DatasetSpec {
        generator: Generator { name: GENERATOR_NAME.to_owned(), seed: config.seed },
        grid: config.grid,
        cameras: config.cameras.clone(),
        trajectory_waypoints: config.trajectory.waypoints,
        splits: vec!["train".into(), "val".into(), "test".into()],
        samples_per_shard: config.samples_per_shard,
    };
    let mut writer = DatasetWriter::create(out, spec)?;
    // Simulate a few scenes at a time in parallel, write them in order: memory stays bounded
    // and the bytes do not depend on the thread count.
    let batch = rayon::current_num_threads().max(1) * 2;
    let indices: Vec<usize> = (0..config.indoor_scenes).collect();
    let mut written = 0;
    for chunk in indices.chunks(batch) {
        let scenes: Vec<SimScene> = chunk.par_iter().map(|&i| simulate_scene(config, i)).collect();
        for scene in scenes {
            write_scene(&mut writer, config, scene)?;
            written += 1;
            progress(written);
        }
    }
    writer.finish()
}

fn write_scene(writer: &mut DatasetWriter, config: &DataConfig, scene: SimScene) -> Result<(), DatasetError> {
    let split = split_of(config, scene.index);
    let scene_id = format!("indoor-{:03}", scene.index);
    for (e, episode) in scene.episodes.into_iter().enumerate() {
        let id = format!("s{:03}-e{e:02}", scene.index);
        let mut steps = Vec::with_capacity(episode.steps.len());
        for (s, step) in episode.steps.into_iter().enumerate() {
            let frames = step
                .frames
                .iter()
                .enumerate()
                .map(|(c, image)| writer.write_frame(&id, s, c, image))
                .collect::<Result<Vec<_>, _>>()?;
            let occupancy = step.occupancy.as_ref().map(|o| writer.add_occupancy(o)).transpose()?;
            steps.push(StepRecord {
                time: step.time,
                pose: step.pose,
                frames,
                trajectory: step.trajectory,
                occupancy,
                pedestrians: step.pedestrians,
            });
        }
        let first_frames: Vec<String> = steps.iter().map(|s| s.frames[0].clone()).collect();
        writer.add_episode(&EpisodeRecord {
            episode_id: id.clone(),
            scene_id: scene_id.clone(),
            split: split.to_owned(),
            task: episode.task,
            instruction: episode.instruction,
            goal: Some(episode.goal),
            steps,
        })?;
        for (q, qa) in episode.qa.into_iter().enumerate() {
            writer.add_qa(&QaRecord {
                qa_id: format!("{id}-q{q}"),
                scene_id: scene_id.clone(),
                split: split.to_owned(),
                kind: qa.kind,
                question: qa.question,
                answer: qa.answer,
                frames: qa.steps.iter().map(|&s| first_frames[s].clone()).collect(),
            })?;
        }
    }
    Ok(())
}

/// A free point whose true clearance is at least `clearance`, or `None` after many tries.
fn free_point(rng: &mut Rng, planner: &PlannerMap, clearance: f64) -> Option<[f64; 2]> {
    let [x0, y0, x1, y1] = planner.occupied.bounds();
    (0..200)
        .map(|_| [rng.range(x0, x1), rng.range(y0, y1)])
        .find(|&p| planner.clearance.at(p).unwrap_or(0.0) >= clearance)
}

fn walkers(
    rng: &mut Rng,
    planner: &PlannerMap,
    config: &PedestrianConfig,
    start: [f64; 2],
    goal: [f64; 2],
) -> Walkers {
    let mut walkers = Vec::new();
    for _ in 0..config.indoor_count * 20 {
        if walkers.len() == config.indoor_count {
            break;
        }
        let (Some(a), Some(b)) = (free_point(rng, planner, 0.35), free_point(rng, planner, 0.35)) else {
            break;
        };
        let clear = segment_min_distance(&planner.clearance, a, b, 0.025) >= 0.3;
        let away = segment_point_distance(a, b, start) > 1.0 && segment_point_distance(a, b, goal) > 1.0;
        if clear && away && (a[0] - b[0]).hypot(a[1] - b[1]) > 1.5 {
            let speed = rng.range(config.speed[0], config.speed[1]);
            walkers.push(Walker::new(vec![a, b], speed, config.radius, 0.4, 3.0));
        }
    }
    Walkers::new(walkers)
}

fn simulate_scene(config: &DataConfig, index: usize) -> SimScene {
    let seed = scene_seed(config, index);
    let world = generate_indoor(&config.indoor, seed);
    let planner = PlannerMap::new(traversability_map(&world, config.planner.z_limit), config.planner, seed);
    let rng = Rng::new(seed).fork(1);
    let episodes = (0..config.episodes_per_scene)
        .filter_map(|e| simulate_episode(config, &world, &planner, &mut rng.fork(e as u64)))
        .collect();
    SimScene { index, episodes }
}

fn simulate_episode(
    config: &DataConfig,
    world: &VoxelWorld,
    planner: &PlannerMap,
    rng: &mut Rng,
) -> Option<SimEpisode> {
    let (lo, hi) = (config.goal_distance[0], config.goal_distance[1]);
    for _ in 0..ATTEMPTS {
        let start = free_point(rng, planner, 0.45)?;
        let goal = free_point(rng, planner, 0.45)?;
        let distance = (goal[0] - start[0]).hypot(goal[1] - start[1]);
        if !(lo..=hi).contains(&distance) || planner.privileged_path(start, goal, None).is_none() {
            continue;
        }
        let start_pose =
            Pose2::new(start[0], start[1], rng.range(-std::f64::consts::PI, std::f64::consts::PI));
        let mut crowd = if rng.chance(config.pedestrians.indoor_chance) {
            walkers(rng, planner, &config.pedestrians, start, goal)
        } else {
            Walkers::default()
        };
        let run = planner.plan_episode(start_pose, goal, &mut crowd, Knowledge::Observed);
        if run.outcome != Outcome::Reached {
            continue;
        }
        let vln = rng.unit() * (config.tasks.pointgoal + config.tasks.vln) >= config.tasks.pointgoal;
        let (task, instruction) = if vln {
            (TaskKind::Vln, vln_instruction(world, &run.poses, rng))
        } else {
            (TaskKind::PointGoal, pointgoal_instruction(&start_pose, goal, rng))
        };
        let dt = config.planner.controller.dt;
        let p = &config.pedestrians;
        let steps: Vec<SimStep> = (0..run.poses.len())
            .step_by(config.record_every)
            .map(|i| {
                let pose = run.poses[i];
                let persons: Vec<Person> = run.obstacles[i]
                    .iter()
                    .map(|o| Person { position: o.position, radius: o.radius, height: p.height })
                    .collect();
                let frames = config.cameras.iter().map(|c| render(world, c, &pose, &persons).rgb).collect();
                let annotated = rng.chance(config.annotated_fraction);
                let occupancy = annotated.then(|| crop_occupancy(world, &pose, &config.grid, &persons));
                let t = &config.trajectory;
                let trajectory = Trajectory::from_world_path(&pose, &run.poses[i..], t.spacing, t.waypoints)
                    .expect("executed poses are finite and non-empty");
                let pedestrians = persons.iter().map(|p| [p.position[0], p.position[1], p.radius]).collect();
                SimStep { time: i as f64 * dt, pose, pedestrians, frames, trajectory, occupancy }
            })
            .collect();
        let qa = draft_qa(config, world, &steps, rng);
        return Some(SimEpisode { task, instruction, goal, steps, qa });
    }
    None
}

fn draft_qa(config: &DataConfig, world: &VoxelWorld, steps: &[SimStep], rng: &mut Rng) -> Vec<SimQa> {
    let mut out = Vec::new();
    for q in 0..config.qa_per_episode * 4 {
        if out.len() == config.qa_per_episode {
            break;
        }
        if q % 2 == 0 {
            let s = rng.below(steps.len() as u64) as usize;
            let step = &steps[s];
            let camera = &config.cameras[0];
            let depth = render(world, camera, &step.pose, &[]).depth;
            let visible = visible_objects(world, camera, &step.pose, &depth);
            if let Some((question, answer)) =
                image_qa(world, &visible, step.occupancy.as_ref(), &config.grid, rng)
            {
                out.push(SimQa { kind: QaKind::Image, question, answer, steps: vec![s] });
            }
        } else if steps.len() >= 2 {
            let len = steps.len().min(4);
            let s = rng.below((steps.len() - len + 1) as u64) as usize;
            let clip: Vec<Pose2> = steps[s..s + len].iter().map(|st| st.pose).collect();
            if let Some((question, answer)) = video_qa(world, &clip, rng) {
                out.push(SimQa { kind: QaKind::Video, question, answer, steps: (s..s + len).collect() });
            }
        }
    }
    out
}
