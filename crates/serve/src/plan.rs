//! One step of a session, off the async runtime: decode the frames, plan, and turn the plan into
//! the reply's terms (waypoints, the stop decision, the occupancy bits).

use base64::Engine;
use base64::engine::general_purpose::STANDARD as BASE64;
use data::GridSpec;
use data::dataset::TaskKind;
use data::trajectory::plan_stops;
use model::span_nav::{Bundle, Plan, nav_suffix};
use serde::Serialize;
use std::sync::Arc;
use tokio::sync::Semaphore;

use crate::error::ApiError;
use crate::sessions::SessionState;

/// A step's plan as the server returns it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PlanReply {
    /// `M` waypoints `[x, y, yaw]` in the robot frame at this step (metres, radians; x forward,
    /// y left).
    pub waypoints: Vec<[f32; 3]>,
    /// Whether the robot should stop here: the model's stop output where it has one, otherwise
    /// the last waypoint closer than the server's `--stop-distance`.
    pub stop: bool,
    /// The stop output's probability (absent for a model without one).
    pub stop_probability: Option<f32>,
    /// The decoded occupancy, when asked for and predicted.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub occupancy: Option<OccupancyReply>,
}

/// A predicted occupancy grid: voxel `[z, x, y]` (linear index `i` over `shape`, y fastest) is
/// occupied when bit `i % 8` (least significant first) of byte `i / 8` of `bits` is set, the
/// dataset format's layout (`data::OccupancyGrid`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct OccupancyReply {
    /// `[Z, X, Y]` cells.
    pub shape: [usize; 3],
    /// The cells' extents in the robot frame (metres).
    pub grid: GridSpec,
    /// The packed bits, base64 (RFC 4648, padded).
    pub bits: String,
}

/// The prompt's suffix of a step: the goal (robot frame) for a goal-conditioned task when the
/// model restates it (`span_nav.goal_each_step`), as `prompt::step_suffix` builds it in training.
pub fn step_suffix(bundle: &Bundle, task: TaskKind, goal: Option<[f64; 2]>) -> Result<Vec<u32>, ApiError> {
    let restated = goal.filter(|_| bundle.config.span_nav.goal_each_step && task.is_goal_conditioned());
    bundle.tokenizer.encode(&nav_suffix(restated)).map_err(|e| ApiError::internal(e.message()))
}

/// Runs `work` on one of the server's blocking workers, waiting for a free one; the async
/// runtime's threads never plan.
pub async fn on_worker<T: Send + 'static>(
    workers: &Arc<Semaphore>,
    work: impl FnOnce() -> Result<T, ApiError> + Send + 'static,
) -> Result<T, ApiError> {
    let permit = workers
        .clone()
        .acquire_owned()
        .await
        .map_err(|_| ApiError::unavailable("shutting_down", "the server is stopping"))?;
    tokio::task::spawn_blocking(move || {
        let _permit = permit;
        work()
    })
    .await
    .map_err(|e| ApiError::internal(format!("the step's worker failed: {e}")))?
}

/// Plans one step of `state`'s session from its frames (one per camera, in view order).
pub fn plan_step(
    bundle: &Bundle,
    state: &mut SessionState,
    frames: &[image::RgbImage],
    suffix: &[u32],
    occupancy: Option<GridSpec>,
    stop_distance: f64,
) -> Result<PlanReply, ApiError> {
    let plan = state
        .planner
        .step_images(frames, suffix, &bundle.processor)
        .map_err(|e| ApiError::unprocessable("bad_input", e.message()))?;
    reply(plan, occupancy, stop_distance)
}

fn reply(plan: Plan, occupancy: Option<GridSpec>, stop_distance: f64) -> Result<PlanReply, ApiError> {
    let last = plan.trajectory.last().map(|w| [f64::from(w[0]), f64::from(w[1])]);
    let stop = plan.stops().unwrap_or_else(|| plan_stops(last, stop_distance));
    let occupancy = match occupancy.and_then(|grid| plan.occupancy(grid).map(|cells| (grid, cells))) {
        Some((grid, cells)) => {
            let cells = cells.map_err(|e| ApiError::internal(e.to_string()))?;
            Some(OccupancyReply { shape: grid.shape_zxy(), grid, bits: BASE64.encode(cells.packed()) })
        }
        None => None,
    };
    Ok(PlanReply { waypoints: plan.trajectory, stop, stop_probability: plan.stop_probability, occupancy })
}
