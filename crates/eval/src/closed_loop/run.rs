//! The closed loop: each episode, each plan step, the cameras render, the policy plans, and the
//! robot follows the plan for `record_every` control steps (the interval the model's history is
//! trained at) before the next plan; until the policy stops or the step limit. The records'
//! paths are at the control rate (the agent's poses; the expert's, then the goal), so path
//! lengths, nDTW and the per-step SNS are measured on the motion actually executed.
//!
//! The output directory holds `run.json` (what is evaluated), `records/<episode>.json` (one per
//! finished episode, written atomically), `pictures/`, and at the end `episodes.jsonl` (the
//! records in episode order, `eval metrics`' input) and `report.json`. Re-running the same
//! command skips the episodes with a record, so an interrupted evaluation resumes where it
//! stopped and ends with the same report.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use data::generate::DataConfig;
use data::occupancy::OccupancyGrid;
use data::trajectory::Trajectory;
use data::world::crop_occupancy;
use serde::{Deserialize, Serialize};

use super::config::{ClosedLoopConfig, plan_stops};
use super::episodes::{EvalEpisode, EvalScene};
use super::picture::{episode_picture, occupancy_pair};
use super::policy::Policy;
use super::record::ClosedLoopRecord;
use super::sim::Sim;
use crate::episodes::EpisodeRecord;

/// What an output directory evaluates; a re-run must match it to resume.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunSpec {
    pub policy: String,
    /// The export bundle (learned policies).
    pub bundle: Option<PathBuf>,
    pub split: String,
    pub config: ClosedLoopConfig,
}

const RECORDS: &str = "records";
const PICTURES: &str = "pictures";
const SPEC: &str = "run.json";
pub const EPISODES_FILE: &str = "episodes.jsonl";

/// Writes `bytes` to `path` durably (`data::durable`).
fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    data::durable::write_file(path, bytes).context("cannot write")
}

/// Prepares `out` for `spec`: creates it, or checks that an existing run evaluates the same.
pub fn open_run(out: &Path, spec: &RunSpec) -> Result<()> {
    let path = out.join(SPEC);
    if path.exists() {
        let text =
            std::fs::read_to_string(&path).with_context(|| format!("{}: cannot read", path.display()))?;
        let before: RunSpec = serde_json::from_str(&text)
            .with_context(|| format!("{}: not a closed-loop run spec", path.display()))?;
        if before != *spec {
            bail!(
                "{} evaluates something else ({}); use another --out or remove it\n  before: {}\n  now:    {}",
                out.display(),
                path.display(),
                serde_json::to_string(&before)?,
                serde_json::to_string(spec)?
            );
        }
    } else if out.exists() && std::fs::read_dir(out)?.next().is_some() {
        bail!("{} exists and is not a closed-loop run directory (no {SPEC})", out.display());
    }
    std::fs::create_dir_all(out.join(RECORDS))
        .with_context(|| format!("{}: cannot create", out.display()))?;
    std::fs::create_dir_all(out.join(PICTURES))?;
    write_atomic(&path, serde_json::to_string_pretty(spec)?.as_bytes())
}

/// Runs every episode of `scenes` that has no record in `out` yet (see [`open_run`]) and
/// returns all records in episode order. `progress` is called after each episode.
pub fn run_episodes(
    policy: &mut dyn Policy,
    scenes: &[EvalScene],
    data: &DataConfig,
    config: &ClosedLoopConfig,
    out: &Path,
    progress: &dyn Fn(&ClosedLoopRecord),
) -> Result<Vec<ClosedLoopRecord>> {
    let mut records = Vec::new();
    for scene in scenes {
        for episode in &scene.episodes {
            let path = out.join(RECORDS).join(format!("{}.json", episode.episode_id));
            if !path.exists() {
                let (record, pictures) = run_episode(policy, scene, episode, data, config)?;
                for (name, image) in pictures {
                    let target = out.join(PICTURES).join(name);
                    image.save(&target).with_context(|| format!("{}: cannot write", target.display()))?;
                }
                write_atomic(&path, serde_json::to_string(&record)?.as_bytes())?;
            }
            // Every record is read back from its file, so a resumed evaluation reports from
            // exactly the numbers an uninterrupted one does.
            let text =
                std::fs::read_to_string(&path).with_context(|| format!("{}: cannot read", path.display()))?;
            let record: ClosedLoopRecord = serde_json::from_str(&text)
                .with_context(|| format!("{}: not an episode record", path.display()))?;
            progress(&record);
            records.push(record);
        }
    }
    let lines: Vec<String> = records.iter().map(serde_json::to_string).collect::<Result<_, _>>()?;
    write_atomic(&out.join(EPISODES_FILE), (lines.join("\n") + "\n").as_bytes())?;
    Ok(records)
}

/// The plans an episode may make before it ends at the step limit: `step_limit_factor` times the
/// expert's, at least `min_step_limit`.
pub fn plan_limit(config: &ClosedLoopConfig, episode: &EvalEpisode) -> usize {
    config.min_step_limit.max((config.step_limit_factor * episode.expert_plans as f64).ceil() as usize)
}

/// Whether plan number `plan_number` (1-based) of `episode` stops the episode: the policy's own
/// decision `decided` where it has one, the stop rule ([`plan_stops`]) otherwise; an error when a
/// waypoint is not finite.
pub fn stops(
    plan: &Trajectory,
    decided: Option<bool>,
    config: &ClosedLoopConfig,
    episode: &EvalEpisode,
    plan_number: usize,
) -> Result<bool> {
    if let Some(i) = plan.first_non_finite() {
        bail!("episode {}, plan {plan_number}: waypoint {i} is not finite", episode.episode_id);
    }
    Ok(decided.unwrap_or_else(|| plan_stops(plan.waypoints.last().map(|w| [w.x, w.y]), config.stop_distance)))
}

/// One episode in the loop; its record and pictures (file name, image).
fn run_episode(
    policy: &mut dyn Policy,
    scene: &EvalScene,
    episode: &EvalEpisode,
    data: &DataConfig,
    config: &ClosedLoopConfig,
) -> Result<(ClosedLoopRecord, Vec<(String, image::RgbImage)>)> {
    let prepared = &scene.prepared;
    policy.begin(episode, prepared).with_context(|| format!("episode {}", episode.episode_id))?;
    let mut sim = Sim::new(prepared, data, episode.start, episode.crowd.clone());
    let limit = plan_limit(config, episode);
    let (mut stopped, mut social_violations, mut plans) = (false, 0, 0);
    let mut occupancy: Vec<(OccupancyGrid, OccupancyGrid)> = Vec::new();
    while plans < limit {
        let frames = if policy.needs_frames() { sim.frames(&data.cameras) } else { Vec::new() };
        let observation = sim.observation(&frames, episode.goal);
        let planned = policy
            .plan(&observation)
            .with_context(|| format!("episode {}, plan {plans}", episode.episode_id))?;
        plans += 1;
        if let Some(predicted) = planned.occupancy {
            let truth = crop_occupancy(&prepared.world, &sim.pose, &data.grid, &sim.persons());
            occupancy.push((predicted, truth));
        }
        if stops(&planned.trajectory, planned.stop, config, episode, plans)? {
            stopped = true;
            break;
        }
        let plan = planned.trajectory.to_world(&sim.pose);
        social_violations += sim.follow(&plan, data.record_every, config.lookahead, config.personal_space);
    }
    let occupancy_iou = (!occupancy.is_empty()).then(|| {
        let sum: f64 = occupancy.iter().map(|(p, t)| p.iou(t).expect("the same grid")).sum();
        sum / occupancy.len() as f64
    });
    let record = ClosedLoopRecord {
        metrics_input: EpisodeRecord {
            episode_id: episode.episode_id.clone(),
            reference_path: episode.reference_path.clone(),
            agent_path: sim.poses.iter().map(|p| [p.x, p.y]).collect(),
            stopped,
            geodesic_start_distance: Some(episode.geodesic_start_distance),
            collisions: sim.collisions,
            social_violations,
            success_distance: Some(episode.success_distance),
        },
        task: episode.task,
        scene_id: episode.scene_id.clone(),
        instruction: episode.instruction.clone(),
        policy: policy.name().to_owned(),
        plans,
        end: if stopped { "stop" } else { "step_limit" }.to_owned(),
        occupancy_iou,
        collision_points: sim.collision_points.clone(),
    };
    let mut pictures =
        vec![(format!("{}.png", episode.episode_id), episode_picture(prepared, &record, &sim.poses))];
    if let Some((predicted, truth)) = occupancy.get(occupancy.len() / 2) {
        pictures.push((format!("{}-occupancy.png", episode.episode_id), occupancy_pair(predicted, truth)));
    }
    Ok((record, pictures))
}
