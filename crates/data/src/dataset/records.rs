//! The JSON Lines records of a dataset (`episodes.jsonl`, `qa.jsonl`) and their checks.

use std::path::{Component, Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::manifest::Manifest;
use crate::pose::Pose2;
use crate::trajectory::Trajectory;

/// The navigation task an episode belongs to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum TaskKind {
    /// Reach a goal given as coordinates in the start frame.
    PointGoal,
    /// Follow a natural-language route instruction.
    Vln,
    /// Reach a target along sidewalks among pedestrians.
    Urban,
}

impl TaskKind {
    /// Whether the task is to reach a known position (point goal, urban), so that its goal can be
    /// restated in the robot's frame at every step; a VLN route is known only from its words.
    pub fn is_goal_conditioned(self) -> bool {
        matches!(self, Self::PointGoal | Self::Urban)
    }

    /// The task's name as records write it: `pointgoal`, `vln`, `urban`.
    pub fn name(self) -> &'static str {
        match self {
            Self::PointGoal => "pointgoal",
            Self::Vln => "vln",
            Self::Urban => "urban",
        }
    }
}

/// One control step of an episode.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StepRecord {
    /// Seconds since the episode started; non-decreasing over steps.
    pub time: f64,
    /// Robot pose in the world (scene) frame, `[x, y, yaw]`.
    pub pose: Pose2,
    /// One frame per camera, in the manifest's camera order: paths relative to the dataset.
    pub frames: Vec<String>,
    /// Depth images (format version 2): empty when the step has no depth, otherwise one per
    /// camera in the manifest's order, paths relative to the dataset
    /// (`depth/<key>/<step:05>_<camera>.png`, 16-bit grey PNG in millimetres along the optical
    /// axis; read them with `Dataset::read_depth`).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub depth: Vec<String>,
    /// Ground-truth trajectory: the next `M` waypoints in the robot frame at this step.
    pub trajectory: Trajectory,
    /// Occupancy sample index for this step, or `null` when the step has no occupancy label.
    pub occupancy: Option<u64>,
    /// Dynamic obstacles (pedestrians) at this step, `[x, y, radius]` in the world frame;
    /// omitted when there are none.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub pedestrians: Vec<[f64; 3]>,
}

/// One navigation episode: an instruction and its steps.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EpisodeRecord {
    pub episode_id: String,
    pub scene_id: String,
    pub split: String,
    pub task: TaskKind,
    pub instruction: String,
    /// Goal position in the world frame, metres: required for the goal-conditioned tasks
    /// (`pointgoal`, `urban`), whose prompt restates it at every step; optional for `vln`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub goal: Option<[f64; 2]>,
    pub steps: Vec<StepRecord>,
}

/// Image QA (one frame set) or video QA (a short clip).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum QaKind {
    Image,
    Video,
}

/// A question-answer sample for co-training.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct QaRecord {
    pub qa_id: String,
    pub scene_id: String,
    pub split: String,
    pub kind: QaKind,
    pub question: String,
    pub answer: String,
    /// Frames the question is about, in time order: paths relative to the dataset.
    pub frames: Vec<String>,
}

/// A JSON Lines record that knows how to check itself.
pub trait Record: serde::de::DeserializeOwned + Serialize {
    /// Every problem with the record, empty when it is valid.
    fn problems(&self, ctx: &RecordRules) -> Vec<String>;
}

impl Record for EpisodeRecord {
    fn problems(&self, ctx: &RecordRules) -> Vec<String> {
        self.problems(ctx)
    }
}

impl Record for QaRecord {
    fn problems(&self, ctx: &RecordRules) -> Vec<String> {
        self.problems(ctx)
    }
}

/// What a record is checked against: the dataset's cameras, `M`, splits and occupancy count,
/// whether its format has depth, and the directory its frame paths are relative to.
#[derive(Debug, Clone)]
pub struct RecordRules {
    /// Directory that frame paths are relative to.
    pub root: PathBuf,
    pub cameras: usize,
    /// Whether steps may carry depth (format version 2 and later).
    pub depth: bool,
    pub waypoints: usize,
    pub splits: Vec<String>,
    pub occupancy_samples: u64,
}

impl RecordRules {
    /// The rules of the dataset at `root` described by `manifest`.
    pub fn new(root: &Path, manifest: &Manifest) -> Self {
        Self {
            root: root.to_owned(),
            cameras: manifest.cameras.len(),
            depth: manifest.has_depth_format(),
            waypoints: manifest.trajectory_waypoints,
            splits: manifest.splits.keys().cloned().collect(),
            occupancy_samples: manifest.counts.occupancy_samples,
        }
    }
}

/// `[A-Za-z0-9_-.]+`, not starting with a dot: safe as an id and as a path component.
pub(crate) fn is_safe_name(name: &str) -> bool {
    !name.is_empty()
        && !name.starts_with('.')
        && name.chars().all(|c| c.is_ascii_alphanumeric() || matches!(c, '_' | '-' | '.'))
}

/// A relative path with only normal components (no `..`, no root, not empty).
pub(crate) fn is_relative_inside(path: &str) -> bool {
    let path = Path::new(path);
    path.components().next().is_some() && path.components().all(|c| matches!(c, Component::Normal(_)))
}

/// Checks a referenced file (`kind` is `frame` or `depth`): relative, inside, present.
fn check_file(ctx: &RecordRules, what: &str, kind: &str, file: &str, problems: &mut Vec<String>) {
    if !is_relative_inside(file) {
        problems.push(format!("{what}: {kind} path {file:?} is not a relative path inside the dataset"));
    } else if !ctx.root.join(file).is_file() {
        problems.push(format!("{what}: {kind} file {file:?} is missing"));
    }
}

fn check_frame(ctx: &RecordRules, what: &str, frame: &str, problems: &mut Vec<String>) {
    check_file(ctx, what, "frame", frame, problems);
}

/// A step's depth: none, or one existing file per camera, and only where the format has depth.
fn check_depth(ctx: &RecordRules, what: &str, depth: &[String], problems: &mut Vec<String>) {
    if depth.is_empty() {
        return;
    }
    if !ctx.depth {
        problems.push(format!(
            "{what}: has `depth`, but a version-1 dataset has no depth (depth needs format version 2)"
        ));
        return;
    }
    if depth.len() != ctx.cameras {
        problems.push(format!(
            "{what}: {} depth images, expected none or one per camera ({})",
            depth.len(),
            ctx.cameras
        ));
    }
    for file in depth {
        check_file(ctx, what, "depth", file, problems);
    }
}

fn check_ids(
    id_key: &str,
    id: &str,
    scene_id: &str,
    split: &str,
    ctx: &RecordRules,
    problems: &mut Vec<String>,
) {
    if !is_safe_name(id) {
        problems.push(format!("`{id_key}` {id:?} is not [A-Za-z0-9_-.]"));
    }
    if !is_safe_name(scene_id) {
        problems.push(format!("`scene_id` {scene_id:?} is not [A-Za-z0-9_-.]"));
    }
    if !ctx.splits.iter().any(|s| s == split) {
        problems.push(format!("split {split:?} is not one of the manifest's splits {:?}", ctx.splits));
    }
}

impl EpisodeRecord {
    /// Every problem with this episode, empty when it is valid.
    pub(crate) fn problems(&self, ctx: &RecordRules) -> Vec<String> {
        let mut problems = Vec::new();
        let id = &self.episode_id;
        check_ids("episode_id", id, &self.scene_id, &self.split, ctx, &mut problems);
        if let Some(goal) = self.goal.filter(|g| !(g[0].is_finite() && g[1].is_finite())) {
            problems.push(format!("episode {id}: goal {goal:?} is not finite"));
        }
        if self.goal.is_none() && self.task.is_goal_conditioned() {
            let task = serde_json::to_string(&self.task).expect("a unit variant serialises");
            problems.push(format!("episode {id}: task {task} needs a `goal` (world frame, metres)"));
        }
        if self.steps.is_empty() {
            problems.push(format!("episode {id}: has no steps"));
        }
        let mut previous_time = f64::NEG_INFINITY;
        for (s, step) in self.steps.iter().enumerate() {
            let what = format!("episode {id} step {s}");
            if !step.time.is_finite() || step.time < previous_time {
                problems.push(format!("{what}: time {} is not finite and non-decreasing", step.time));
            }
            previous_time = step.time;
            if !step.pose.is_finite() {
                problems.push(format!("{what}: pose {:?} is not finite", step.pose));
            }
            if step.frames.len() != ctx.cameras {
                problems.push(format!(
                    "{what}: {} frames, expected one per camera ({})",
                    step.frames.len(),
                    ctx.cameras
                ));
            }
            for frame in &step.frames {
                check_frame(ctx, &what, frame, &mut problems);
            }
            check_depth(ctx, &what, &step.depth, &mut problems);
            if step.trajectory.len() != ctx.waypoints {
                problems.push(format!(
                    "{what}: trajectory has {} waypoints, expected {}",
                    step.trajectory.len(),
                    ctx.waypoints
                ));
            }
            if let Some(w) = step.trajectory.first_non_finite() {
                problems.push(format!("{what}: trajectory waypoint {w} is not finite"));
            }
            if step.pedestrians.iter().flatten().any(|v| !v.is_finite()) {
                problems.push(format!("{what}: a pedestrian position is not finite"));
            }
            if let Some(sample) = step.occupancy.filter(|&o| o >= ctx.occupancy_samples) {
                problems.push(format!(
                    "{what}: occupancy sample {sample} out of range (dataset has {})",
                    ctx.occupancy_samples
                ));
            }
        }
        problems
    }
}

impl QaRecord {
    /// Every problem with this QA sample, empty when it is valid.
    pub(crate) fn problems(&self, ctx: &RecordRules) -> Vec<String> {
        let mut problems = Vec::new();
        check_ids("qa_id", &self.qa_id, &self.scene_id, &self.split, ctx, &mut problems);
        let what = format!("qa {}", self.qa_id);
        if self.question.trim().is_empty() || self.answer.trim().is_empty() {
            problems.push(format!("{what}: question and answer must not be empty"));
        }
        if self.frames.is_empty() {
            problems.push(format!("{what}: has no frames"));
        }
        for frame in &self.frames {
            check_frame(ctx, &what, frame, &mut problems);
        }
        problems
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn task_names_are_the_serialised_names() {
        for task in [TaskKind::PointGoal, TaskKind::Vln, TaskKind::Urban] {
            assert_eq!(serde_json::to_value(task).unwrap(), task.name());
        }
    }
}
