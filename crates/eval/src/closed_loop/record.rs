//! What the closed loop writes per episode (`records/<episode>.json`, a line of `episodes.jsonl`).

use data::dataset::TaskKind;
use serde::{Deserialize, Serialize};

use crate::episodes::EpisodeRecord;

/// One evaluated episode: the `eval metrics` record plus what the closed loop knows.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ClosedLoopRecord {
    #[serde(flatten)]
    pub metrics_input: EpisodeRecord,
    pub task: TaskKind,
    pub scene_id: String,
    pub instruction: String,
    pub policy: String,
    /// Plans made.
    pub plans: usize,
    /// `stop` (the policy stopped) or `step_limit`.
    pub end: String,
    /// Mean occupied-class IoU of the predicted occupancy against the ground truth at each plan
    /// (policies that predict occupancy).
    pub occupancy_iou: Option<f64>,
    /// Where the collisions happened, metres.
    pub collision_points: Vec<[f64; 2]>,
}
