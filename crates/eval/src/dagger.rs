//! DAgger data (Ross et al., 2011; the paper collects one extra round of it): a learned policy
//! drives the closed loop on a split's episodes, the privileged A*+VO expert labels every state it
//! visits, and the labelled states are written, after every record of the dataset the policy was
//! trained on, as a new dataset (`eval dagger`).
//!
//! A dataset's expert never leaves its own path, so a policy trained on it has never seen a state
//! off that path: pressed against a wall, turned away from the route, hovering beside the goal.
//! Here every plan step of the learner's episode becomes a step record: the cameras' frames and the
//! occupancy at the learner's pose, and as its trajectory the plan the expert makes from there
//! (`Privileged`, resampled like the dataset's labels; near the goal that is the stop the learner
//! should make). The robot then follows the learner's plan (or, with probability `β` per plan step,
//! the expert's: DAgger's mixture policy), as in the benchmark, until that plan stops or the
//! benchmark's step limit. A body pressed against an obstacle is a state the expert's controller
//! has no motion from (its rectangular footprint overlaps what the simulator's disc only touches)
//! and would label a stop; there the label backs away from the obstacle and then takes the geodesic
//! route to the goal for the disc (`route_label`), and after `MAX_CONTACT_STEPS` such steps in a
//! row the episode ends. Steps are `record_every` control steps apart, the interval of the
//! dataset's steps and of the model's history. Every step has an occupancy label (the simulator
//! knows the world). A DAgger episode is the episode's id with `-dagger{round}` and keeps its
//! scene, split, task, instruction and goal.

use std::path::Path;

use anyhow::{Context, Result, bail};
use data::dataset::{Dataset, DatasetSpec, DatasetWriter, EpisodeRecord, Generator, Manifest, StepRecord};
use data::generate::{DataConfig, pedestrian_records};
use data::planner::{Outcome, geodesic_route};
use data::pose::Pose2;
use data::rng::Rng;
use data::trajectory::Trajectory;
use data::world::crop_occupancy;
use image::RgbImage;

use crate::closed_loop::policy::episode_seed;
use crate::closed_loop::{
    ClosedLoopConfig, EvalEpisode, EvalScene, PlanShape, Policy, Privileged, Sim, plan_limit, stops,
};

/// What a DAgger collection wrote.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct DaggerCounts {
    pub episodes: usize,
    pub steps: usize,
    /// Episodes ended by a stop (of the learner's plan, or of the expert's where it drove).
    pub stops: usize,
    /// Episodes ended pressed against an obstacle (`MAX_CONTACT_STEPS` in a row, or no route
    /// from there); the others ran to the step limit.
    pub expert_stuck: usize,
    /// Steps whose expert label is a stop (the stop rule applied to the label).
    pub stop_labels: usize,
    /// Steps pressed against an obstacle, labelled with the geodesic route.
    pub route_labels: usize,
}

/// A DAgger round to collect.
pub struct Round<'a> {
    /// The dataset the learner was trained on; its records come first in the new dataset.
    pub source: &'a Dataset,
    /// The round's number, in the new episodes' ids.
    pub number: u32,
    /// `β` of DAgger's mixture policy: the probability that a plan step executes the expert's
    /// plan instead of the learner's (each step drawn from a generator seeded by the new
    /// episode's id). 0 drives with the learner alone.
    pub expert_share: f64,
    /// The new dataset's directory; must not exist.
    pub out: &'a Path,
}

/// The closed loop a round drives.
struct Harness<'a> {
    data: &'a DataConfig,
    config: &'a ClosedLoopConfig,
    round: u32,
    expert_share: f64,
}

/// Writes `round.out`: every record of `round.source` (`DatasetWriter::append`), then one DAgger
/// episode per episode of `scenes`, driven by `learner`. The source must have `data`'s grid,
/// cameras, waypoints, seed, and its scenes in `data`'s splits. `progress` is called with each
/// finished episode's id. Nothing is left at `round.out` unless every episode was written.
pub fn collect(
    learner: &mut dyn Policy,
    scenes: &[EvalScene],
    data: &DataConfig,
    config: &ClosedLoopConfig,
    round: &Round,
    progress: &dyn Fn(&str),
) -> Result<(Manifest, DaggerCounts)> {
    let Round { source, number, expert_share, out } = *round;
    if !(0.0..=1.0).contains(&expert_share) {
        bail!("the expert's share of the plan steps must lie in [0, 1], got {expert_share}");
    }
    check_scenes(source, data, scenes)?;
    let spec = DatasetSpec {
        generator: Generator { name: "span-nav eval dagger".into(), seed: source.manifest().generator.seed },
        grid: data.grid,
        cameras: data.cameras.clone(),
        trajectory_waypoints: data.trajectory.waypoints,
        splits: source.manifest().splits.keys().cloned().collect(),
        samples_per_shard: data.samples_per_shard,
    };
    let mut writer = DatasetWriter::create(out, spec)?;
    writer
        .append(source)
        .with_context(|| format!("copying {} into {}", source.root().display(), out.display()))?;
    let shape = PlanShape { waypoints: data.trajectory.waypoints, spacing: data.trajectory.spacing };
    let mut expert = Privileged::new(shape, Privileged::lookahead_for(shape, data));
    let harness = Harness { data, config, round: number, expert_share };
    let mut counts = DaggerCounts::default();
    for scene in scenes {
        for episode in &scene.episodes {
            let record = dagger_episode(learner, &mut expert, scene, episode, &harness, &mut writer)
                .with_context(|| format!("episode {}", episode.episode_id))?;
            // An episode that starts where the expert has no plan has nothing to record.
            if !record.episode.steps.is_empty() {
                counts.episodes += 1;
                counts.steps += record.episode.steps.len();
                counts.stops += usize::from(record.stopped);
                counts.expert_stuck += usize::from(record.expert_stuck);
                counts.stop_labels += record.stop_labels;
                counts.route_labels += record.route_labels;
                writer.add_episode(&record.episode)?;
            }
            progress(&record.episode.episode_id);
        }
    }
    Ok((writer.finish()?, counts))
}

/// Checks that `source` was generated from `data`'s scenes: the same generator seed, and each
/// scene of `scenes` that the source holds in the same split. Otherwise the new episodes would
/// carry the source's scene ids for other worlds.
fn check_scenes(source: &Dataset, data: &DataConfig, scenes: &[EvalScene]) -> Result<()> {
    let manifest = source.root().join(data::dataset::MANIFEST_FILE);
    let seed = source.manifest().generator.seed;
    if seed != data.seed {
        bail!(
            "{}: generated with seed {seed}, the data config with seed {}: the dataset must come from \
             the data config the closed loop draws its scenes from",
            manifest.display(),
            data.seed
        );
    }
    let mut splits = std::collections::HashMap::new();
    for record in source.episodes()? {
        let record = record?;
        splits.entry(record.scene_id).or_insert(record.split);
    }
    for scene in scenes {
        let (id, split) = (scene.prepared.scene.id(), data::generate::split_of(data, scene.prepared.scene));
        if let Some(theirs) = splits.get(&id).filter(|theirs| *theirs != split) {
            bail!(
                "{}: scene {id} is in split `{theirs}`, the data config puts it in `{split}`: the dataset \
                 must come from the data config the closed loop draws its scenes from",
                manifest.display()
            );
        }
    }
    Ok(())
}

/// One DAgger episode, its frames and occupancy already written.
struct DaggerEpisode {
    episode: EpisodeRecord,
    stopped: bool,
    expert_stuck: bool,
    stop_labels: usize,
    route_labels: usize,
}

fn dagger_episode(
    learner: &mut dyn Policy,
    expert: &mut Privileged,
    scene: &EvalScene,
    episode: &EvalEpisode,
    harness: &Harness,
    writer: &mut DatasetWriter,
) -> Result<DaggerEpisode> {
    let Harness { data, config, round, expert_share } = *harness;
    let prepared = &scene.prepared;
    let id = format!("{}-dagger{round}", episode.episode_id);
    learner.begin(episode, prepared)?;
    expert.begin(episode, prepared)?;
    let mut sim = Sim::new(prepared, data, episode.start, episode.crowd.clone());
    let mut executes_expert = Rng::new(episode_seed(&id));
    let (mut steps, mut stopped, mut expert_stuck) = (Vec::new(), false, false);
    let (mut stop_labels, mut route_labels, mut contact_in_a_row) = (0, 0, 0);
    for plan in 0..plan_limit(config, episode) {
        let rendered = sim.rendered(&data.cameras);
        let frames: Vec<RgbImage> = rendered.iter().map(|f| f.rgb.clone()).collect();
        let observation = sim.observation(&frames, episode.goal);
        let (mut label, outcome) = expert.plan_run(&observation)?;
        let label_stops = stops(&label, None, config, episode, plan + 1)?;
        if label_stops && outcome != Outcome::Reached {
            // Pressed against an obstacle: the recovery leads away, unless the learner has
            // stayed here for `MAX_CONTACT_STEPS` plans already.
            let recovery = if contact_in_a_row < MAX_CONTACT_STEPS {
                route_label(&sim, data, episode.goal)?
            } else {
                None
            };
            let Some(recovery) = recovery else {
                expert_stuck = true;
                break;
            };
            label = recovery;
            contact_in_a_row += 1;
            route_labels += 1;
        } else {
            contact_in_a_row = 0;
            stop_labels += usize::from(label_stops);
        }
        let learned = learner.plan(&observation)?;
        let persons = sim.persons();
        let occupancy = crop_occupancy(&prepared.world, &sim.pose, &data.grid, &persons);
        steps.push(StepRecord {
            time: (plan * data.record_every) as f64 * data.planner.controller.dt,
            pose: sim.pose,
            frames: frames
                .iter()
                .enumerate()
                .map(|(camera, image)| writer.write_frame(&id, plan, camera, image))
                .collect::<Result<_, _>>()?,
            depth: rendered
                .iter()
                .enumerate()
                .map(|(camera, frame)| writer.write_depth(&id, plan, camera, &frame.depth))
                .collect::<Result<_, _>>()?,
            trajectory: label.clone(),
            occupancy: Some(writer.add_occupancy(&occupancy)?),
            pedestrians: pedestrian_records(&persons),
        });
        let (executed, decided) = if executes_expert.chance(expert_share) {
            (&label, None)
        } else {
            (&learned.trajectory, learned.stop)
        };
        if stops(executed, decided, config, episode, plan + 1)? {
            stopped = true;
            break;
        }
        sim.follow(&executed.to_world(&sim.pose), data.record_every, config.lookahead, config.personal_space);
    }
    let split = data::generate::split_of(data, scene.prepared.scene).to_owned();
    let episode = EpisodeRecord {
        episode_id: id,
        scene_id: episode.scene_id.clone(),
        split,
        task: episode.task,
        instruction: episode.instruction.clone(),
        goal: Some(episode.goal),
        steps,
    };
    Ok(DaggerEpisode { episode, stopped, expert_stuck, stop_labels, route_labels })
}

/// Consecutive plan steps pressed against an obstacle that are recorded (with the recovery
/// label) before the episode ends: enough for the follower to turn round on that label and
/// drive clear (3-7 plans on the tiny world's walls; tested); a learner that has not turned
/// away by then only adds copies of the same state.
pub const MAX_CONTACT_STEPS: usize = 8;

/// How far the recovery label backs away from the obstacle a body is pressed against, straight
/// up the clearance field, before the route, metres: two waypoints, so that the point a follower
/// steers for lies on it. A route that starts at the contact runs tangent to the obstacle, and
/// the follower's arc towards it, which leaves along the robot's heading, would clip the
/// obstacle again; a point well off the heading makes it turn in place first.
const BACK_OFF: f64 = 0.5;

/// The label of a state the expert's controller has no motion from: straight away from the
/// nearest obstacle (up the clearance field's gradient) for up to `BACK_OFF` metres while the
/// simulator's body fits (`Sim::clears_static`), then the geodesic route to `goal` for that body
/// (a disc of the body's radius with the simulator's half-cell margin;
/// `data::planner::geodesic_route`); as poses heading along the segments, resampled like the
/// dataset's labels. `None` where the field is flat there or no route leaves the backed-off cell.
pub fn route_label(sim: &Sim, data: &DataConfig, goal: [f64; 2]) -> Result<Option<Trajectory>> {
    let clearance = &sim.scene().planner.clearance;
    let step = clearance.resolution;
    let at = |p: [f64; 2]| clearance.at(p).unwrap_or(0.0);
    let (pose, p) = (sim.pose, [sim.pose.x, sim.pose.y]);
    let (gx, gy) = (
        at([p[0] + step, p[1]]) - at([p[0] - step, p[1]]),
        at([p[0], p[1] + step]) - at([p[0], p[1] - step]),
    );
    let norm = gx.hypot(gy);
    if norm == 0.0 {
        return Ok(None);
    }
    let along = |d: f64| [p[0] + d * gx / norm, p[1] + d * gy / norm];
    let mut length = 0.0;
    while length < BACK_OFF && sim.clears_static(along(length + step / 2.0)) {
        length += step / 2.0;
    }
    let backed_off = along(length);
    let mut path = vec![p, backed_off];
    let Some(route) = geodesic_route(clearance, sim.radius() + step / 2.0, backed_off, goal) else {
        return Ok(None);
    };
    path.extend(route.into_iter().skip(1));
    let mut poses = vec![pose];
    for w in path.windows(2) {
        poses.push(Pose2::new(w[1][0], w[1][1], (w[1][1] - w[0][1]).atan2(w[1][0] - w[0][0])));
    }
    let t = &data.trajectory;
    Ok(Some(Trajectory::from_world_path(&pose, &poses, t.spacing, t.waypoints)?))
}
