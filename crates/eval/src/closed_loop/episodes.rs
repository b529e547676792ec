//! The closed-loop episodes: the episodes of a split's scenes drawn exactly as `data generate`
//! draws the dataset's (same seeds, same ids), so the `test` split holds only scenes the model
//! never trained on, and the expert's executed run is the reference path.

use data::dataset::TaskKind;
use data::generate::{DataConfig, PreparedScene, draw_episodes, prepare_scene, scenes, split_of};
use data::planner::{Walkers, geodesic_distance};
use data::pose::Pose2;

use super::config::SuccessDistance;

/// One episode to run.
#[derive(Debug, Clone)]
pub struct EvalEpisode {
    /// The dataset's id, `{scene}-e{i:02}`.
    pub episode_id: String,
    pub scene_id: String,
    pub task: TaskKind,
    pub instruction: String,
    pub start: Pose2,
    pub goal: [f64; 2],
    /// The pedestrians at the start.
    pub crowd: Walkers,
    /// The expert's position at every control step, then the goal: metres.
    pub reference_path: Vec<[f64; 2]>,
    /// Plans the expert's run spans (its control steps over `record_every`, rounded up).
    pub expert_plans: usize,
    /// The length `l` of SPL: the geodesic start-to-goal distance on the map for the robot's
    /// footprint (its half width as the disc radius), metres.
    pub geodesic_start_distance: f64,
    pub success_distance: f64,
}

/// A scene with the episodes to run in it.
pub struct EvalScene {
    pub prepared: PreparedScene,
    pub episodes: Vec<EvalEpisode>,
}

/// The scenes of `split` in dataset order with their episodes, the first `limit` episodes in
/// all (every one when `None`). Scenes past the limit are not built.
pub fn split_episodes(
    config: &DataConfig,
    split: &str,
    limit: Option<usize>,
    success: &SuccessDistance,
) -> Vec<EvalScene> {
    let mut out = Vec::new();
    let mut left = limit.unwrap_or(usize::MAX);
    for scene in scenes(config).into_iter().filter(|&s| split_of(config, s) == split) {
        if left == 0 {
            break;
        }
        let prepared = prepare_scene(config, scene);
        let episodes: Vec<EvalEpisode> = draw_episodes(config, &prepared)
            .into_iter()
            .enumerate()
            .take(left)
            .map(|(i, (drawn, _))| {
                let poses = &drawn.run.poses;
                let mut reference_path: Vec<[f64; 2]> = poses.iter().map(|p| [p.x, p.y]).collect();
                reference_path.push(drawn.goal);
                let expert_plans = (poses.len() - 1).div_ceil(config.record_every);
                let start = [drawn.start.x, drawn.start.y];
                let radius = config.planner.robot.width / 2.0;
                // The expert reached the goal, so a route exists; a map too coarse to show it
                // falls back to the expert's path length.
                let geodesic = geodesic_distance(&prepared.planner.clearance, radius, start, drawn.goal)
                    .unwrap_or_else(|| crate::metrics::path_length(&reference_path));
                EvalEpisode {
                    episode_id: format!("{}-e{i:02}", scene.id()),
                    scene_id: scene.id(),
                    task: drawn.task,
                    instruction: drawn.instruction,
                    start: drawn.start,
                    goal: drawn.goal,
                    crowd: drawn.crowd,
                    reference_path,
                    expert_plans,
                    geodesic_start_distance: geodesic,
                    success_distance: match drawn.task {
                        TaskKind::PointGoal => success.pointgoal,
                        TaskKind::Vln => success.vln,
                        TaskKind::Urban => success.urban,
                    },
                }
            })
            .collect();
        left -= episodes.len();
        out.push(EvalScene { prepared, episodes });
    }
    out
}
