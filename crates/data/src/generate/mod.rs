//! `data generate`: procedural scenes, planner-driven episodes, rendered frames, occupancy
//! labels, ground-truth trajectories, instructions and QA, written as a dataset (format v2: every
//! step carries every camera's depth).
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
    goal_update, image_qa, objects_passed, pointgoal_instruction, room_at, urban_instruction, video_qa,
    visible_objects, vln_instruction,
};

use crate::dataset::{
    DatasetError, DatasetSpec, DatasetWriter, EpisodeRecord, Generator, Manifest, QaKind, QaRecord,
    StepRecord, TaskKind,
};
use crate::occupancy::OccupancyGrid;
use crate::planner::{
    Knowledge, MovingDisc, Outcome, PlannedEpisode, PlannerMap, Walker, Walkers, segment_min_distance,
    segment_point_distance,
};
use crate::pose::Pose2;
use crate::rng::Rng;
use crate::trajectory::Trajectory;
use crate::world::{
    Person, VoxelWorld, crop_occupancy, generate_indoor, generate_urban, material, planning_map, render,
};

/// Name written into the manifest's `generator`.
pub const GENERATOR_NAME: &str = "span-nav data generate";

/// Attempts at drawing a start and goal the planner reaches, per episode.
const ATTEMPTS: usize = 12;

/// Starts, goals and walker paths keep this far inside the map, metres.
const EDGE_MARGIN: f64 = 1.0;

/// One recorded step before it is written.
struct SimStep {
    time: f64,
    pose: Pose2,
    pedestrians: Vec<[f64; 3]>,
    frames: Vec<RgbImage>,
    /// Depth per camera (metres along the optical axis, row-major, `f32::INFINITY` for no
    /// surface): written with the step, and the first camera's feeds the QA's visibility checks.
    depth: Vec<Vec<f32>>,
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
    scene: SceneRef,
    episodes: Vec<SimEpisode>,
}

/// The two scene families, like the paper's indoor and outdoor data.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Family {
    Indoor,
    Urban,
}

/// One scene of a dataset: its family and index within the family.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct SceneRef {
    pub family: Family,
    pub index: usize,
}

impl SceneRef {
    /// `indoor-003`, `urban-000`.
    pub fn id(&self) -> String {
        let family = match self.family {
            Family::Indoor => "indoor",
            Family::Urban => "urban",
        };
        format!("{family}-{:03}", self.index)
    }

    /// The inverse of [`SceneRef::id`].
    pub fn parse(id: &str) -> Option<Self> {
        let (family, index) = id.split_once('-')?;
        let family = match family {
            "indoor" => Family::Indoor,
            "urban" => Family::Urban,
            _ => return None,
        };
        Some(Self { family, index: index.parse().ok()? })
    }
}

/// Every scene of the dataset, indoor first, in generation order.
pub fn scenes(config: &DataConfig) -> Vec<SceneRef> {
    let indoor = (0..config.indoor_scenes).map(|index| SceneRef { family: Family::Indoor, index });
    let urban = (0..config.urban_scenes).map(|index| SceneRef { family: Family::Urban, index });
    indoor.chain(urban).collect()
}

/// The split of a scene: in each family the last `test_scenes` are test, the `val_scenes`
/// before them validation, the rest training.
pub fn split_of(config: &DataConfig, scene: SceneRef) -> &'static str {
    let n = match scene.family {
        Family::Indoor => config.indoor_scenes,
        Family::Urban => config.urban_scenes,
    };
    if scene.index >= n - config.test_scenes {
        "test"
    } else if scene.index >= n - config.test_scenes - config.val_scenes {
        "val"
    } else {
        "train"
    }
}

/// The seed of a scene's world and roadmap.
pub fn scene_seed(config: &DataConfig, scene: SceneRef) -> u64 {
    let family = match scene.family {
        Family::Indoor => 0,
        Family::Urban => 1 << 32,
    };
    Rng::new(config.seed).fork(family + scene.index as u64).next_u64()
}

/// Builds a scene's world (what `generate` uses, for tools that need the map).
pub fn scene_world(config: &DataConfig, scene: SceneRef) -> VoxelWorld {
    let seed = scene_seed(config, scene);
    match scene.family {
        Family::Indoor => generate_indoor(&config.indoor, seed),
        Family::Urban => generate_urban(&config.urban, seed),
    }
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
    let all = scenes(config);
    // Simulate a few scenes at a time in parallel, write them in order: memory stays bounded
    // and the bytes do not depend on the thread count.
    let batch = rayon::current_num_threads().max(1) * 2;
    let mut written = 0;
    for chunk in all.chunks(batch) {
        let simulated: Vec<SimScene> = chunk.par_iter().map(|&s| simulate_scene(config, s)).collect();
        for scene in simulated {
            write_scene(&mut writer, config, scene)?;
            written += 1;
            progress(written);
        }
    }
    writer.finish()
}

fn write_scene(writer: &mut DatasetWriter, config: &DataConfig, scene: SimScene) -> Result<(), DatasetError> {
    let split = split_of(config, scene.scene);
    let scene_id = scene.scene.id();
    for (e, episode) in scene.episodes.into_iter().enumerate() {
        let id = format!("{scene_id}-e{e:02}");
        let mut steps = Vec::with_capacity(episode.steps.len());
        for (s, step) in episode.steps.into_iter().enumerate() {
            let frames = step
                .frames
                .iter()
                .enumerate()
                .map(|(c, image)| writer.write_frame(&id, s, c, image))
                .collect::<Result<Vec<_>, _>>()?;
            let depth = step
                .depth
                .iter()
                .enumerate()
                .map(|(c, depth)| writer.write_depth(&id, s, c, depth))
                .collect::<Result<Vec<_>, _>>()?;
            let occupancy = step.occupancy.as_ref().map(|o| writer.add_occupancy(o)).transpose()?;
            steps.push(StepRecord {
                time: step.time,
                pose: step.pose,
                frames,
                depth,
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

/// A free point whose true clearance is at least `clearance`, at least `EDGE_MARGIN` inside
/// the map (the distance field does not see the map's edge) and that `allowed` accepts, or
/// `None` after many tries.
fn free_point(
    rng: &mut Rng,
    planner: &PlannerMap,
    clearance: f64,
    allowed: &dyn Fn([f64; 2]) -> bool,
) -> Option<[f64; 2]> {
    let [x0, y0, x1, y1] = planner.occupied.bounds();
    let (x0, y0, x1, y1) = (x0 + EDGE_MARGIN, y0 + EDGE_MARGIN, x1 - EDGE_MARGIN, y1 - EDGE_MARGIN);
    (0..400)
        .map(|_| [rng.range(x0, x1), rng.range(y0, y1)])
        .find(|&p| planner.clearance.at(p).unwrap_or(0.0) >= clearance && allowed(p))
}

fn walkers(
    rng: &mut Rng,
    planner: &PlannerMap,
    config: &PedestrianConfig,
    count: usize,
    start: [f64; 2],
    goal: [f64; 2],
) -> Walkers {
    let mut walkers = Vec::new();
    for _ in 0..count * 20 {
        if walkers.len() == count {
            break;
        }
        let anywhere = |_: [f64; 2]| true;
        let (Some(a), Some(b)) =
            (free_point(rng, planner, 0.35, &anywhere), free_point(rng, planner, 0.35, &anywhere))
        else {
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

/// A scene prepared for episodes: its world and planner map.
pub struct PreparedScene {
    pub scene: SceneRef,
    pub world: VoxelWorld,
    pub planner: PlannerMap,
}

/// Builds a scene's world and planner map, as `generate` does.
pub fn prepare_scene(config: &DataConfig, scene: SceneRef) -> PreparedScene {
    let world = scene_world(config, scene);
    let planner = PlannerMap::new(
        planning_map(&world, config.planner.z_limit),
        config.planner,
        scene_seed(config, scene),
    );
    PreparedScene { scene, world, planner }
}

/// An episode as drawn, before anything is rendered: the task, start and goal, the pedestrians
/// at the start and the expert's (A*+VO, observed map) executed run.
#[derive(Debug, Clone)]
pub struct DrawnEpisode {
    pub task: TaskKind,
    pub instruction: String,
    pub start: Pose2,
    pub goal: [f64; 2],
    /// The pedestrians before the episode starts (the run moved a copy).
    pub crowd: Walkers,
    pub run: PlannedEpisode,
}

/// Draws every episode of a scene exactly as `generate` does, in the same order: the dataset's
/// episode `{scene}-e{i:02}` is element `i`. Each comes with the generator it leaves behind
/// (the recording draws from it).
pub fn draw_episodes(config: &DataConfig, prepared: &PreparedScene) -> Vec<(DrawnEpisode, Rng)> {
    let rng = Rng::new(scene_seed(config, prepared.scene)).fork(1);
    (0..config.episodes_per_scene)
        .filter_map(|e| {
            let mut rng = rng.fork(e as u64);
            draw_episode(config, prepared, &mut rng).map(|episode| (episode, rng))
        })
        .collect()
}

fn simulate_scene(config: &DataConfig, scene: SceneRef) -> SimScene {
    let prepared = prepare_scene(config, scene);
    let episodes = draw_episodes(config, &prepared)
        .into_iter()
        .map(|(drawn, mut rng)| record_episode(config, &prepared.world, drawn, &mut rng))
        .collect();
    SimScene { scene, episodes }
}

fn draw_episode(config: &DataConfig, prepared: &PreparedScene, rng: &mut Rng) -> Option<DrawnEpisode> {
    let PreparedScene { scene, world, planner } = prepared;
    let (lo, hi) = (config.goal_distance[0], config.goal_distance[1]);
    // Urban episodes start and end on the sidewalk.
    let sidewalk = material("sidewalk");
    let on_sidewalk = |p: [f64; 2]| match (world.x.cell_of(p[0]), world.y.cell_of(p[1])) {
        (Some(ix), Some(iy)) => world.ground(ix, iy) == sidewalk,
        _ => false,
    };
    let allowed: &dyn Fn([f64; 2]) -> bool = match scene.family {
        Family::Indoor => &|_| true,
        Family::Urban => &on_sidewalk,
    };
    for _ in 0..ATTEMPTS {
        let start = free_point(rng, planner, 0.45, allowed)?;
        let goal = free_point(rng, planner, 0.45, allowed)?;
        let distance = (goal[0] - start[0]).hypot(goal[1] - start[1]);
        if !(lo..=hi).contains(&distance) || planner.privileged_path(start, goal, None).is_none() {
            continue;
        }
        let start_pose =
            Pose2::new(start[0], start[1], rng.range(-std::f64::consts::PI, std::f64::consts::PI));
        let p = &config.pedestrians;
        let count = match scene.family {
            Family::Indoor => usize::from(rng.chance(p.indoor_chance)) * p.indoor_count,
            Family::Urban => p.urban_count,
        };
        let crowd = walkers(rng, planner, p, count, start, goal);
        let run = planner.plan_episode(start_pose, goal, &mut crowd.clone(), Knowledge::Observed);
        if run.outcome != Outcome::Reached {
            continue;
        }
        let (task, instruction) = match scene.family {
            Family::Urban => (TaskKind::Urban, urban_instruction(world, &start_pose, goal, &run.poses, rng)),
            Family::Indoor => {
                let vln = rng.unit() * (config.tasks.pointgoal + config.tasks.vln) >= config.tasks.pointgoal;
                if vln {
                    (TaskKind::Vln, vln_instruction(world, &run.poses, rng))
                } else {
                    (TaskKind::PointGoal, pointgoal_instruction(&start_pose, goal, rng))
                }
            }
        };
        return Some(DrawnEpisode { task, instruction, start: start_pose, goal, crowd, run });
    }
    None
}

/// Dynamic obstacles as the people the renderer draws and the occupancy labels hold.
pub fn persons_at(config: &DataConfig, obstacles: &[MovingDisc]) -> Vec<Person> {
    obstacles
        .iter()
        .map(|o| Person { position: o.position, radius: o.radius, height: config.pedestrians.height })
        .collect()
}

/// People as a step record's `pedestrians`: `[x, y, radius]` in the world frame, metres.
pub fn pedestrian_records(persons: &[Person]) -> Vec<[f64; 3]> {
    persons.iter().map(|p| [p.position[0], p.position[1], p.radius]).collect()
}

fn record_episode(config: &DataConfig, world: &VoxelWorld, drawn: DrawnEpisode, rng: &mut Rng) -> SimEpisode {
    let DrawnEpisode { task, instruction, goal, run, .. } = drawn;
    let dt = config.planner.controller.dt;
    // Every `record_every`-th control step, and the last one: the robot at the goal, whose label
    // (all waypoints where it stands) is the stop a policy must learn.
    let last = run.poses.len() - 1;
    let recorded = (0..run.poses.len())
        .step_by(config.record_every)
        .chain((last % config.record_every != 0).then_some(last));
    let steps: Vec<SimStep> = recorded
        .map(|i| {
            let pose = run.poses[i];
            let persons = persons_at(config, &run.obstacles[i]);
            let (frames, depth) = config
                .cameras
                .iter()
                .map(|c| render(world, c, &pose, &persons))
                .map(|f| (f.rgb, f.depth))
                .unzip();
            let annotated = rng.chance(config.annotated_fraction);
            let occupancy = annotated.then(|| crop_occupancy(world, &pose, &config.grid, &persons));
            let t = &config.trajectory;
            let trajectory = Trajectory::from_world_path(&pose, &run.poses[i..], t.spacing, t.waypoints)
                .expect("executed poses are finite and non-empty");
            let pedestrians = pedestrian_records(&persons);
            SimStep { time: i as f64 * dt, pose, pedestrians, frames, depth, trajectory, occupancy }
        })
        .collect();
    let qa = draft_qa(config, world, &steps, rng);
    SimEpisode { task, instruction, goal, steps, qa }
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
            let visible = visible_objects(world, camera, &step.pose, &step.depth[0]);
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
