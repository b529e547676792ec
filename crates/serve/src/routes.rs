//! The native routes (docs/deployment.md): health, the model's description, and sessions that
//! open, step, reset and close.

use std::sync::Arc;
use std::time::Instant;

use axum::Json;
use axum::extract::{Multipart, Path, Query, State};
use axum::http::StatusCode;
use axum::response::IntoResponse;
use data::dataset::TaskKind;
use serde::{Deserialize, Serialize};
use serde_json::{Value, json};

use crate::AppState;
use crate::error::ApiError;
use crate::frames::{camera_frames, read_parts};
use crate::plan::{PlanReply, on_worker, plan_step, step_suffix};
use crate::sessions::SessionSpec;

/// The longest instruction a session takes (characters).
const MAX_INSTRUCTION: usize = 4096;

pub async fn healthz() -> Json<Value> {
    Json(json!({ "status": "ok" }))
}

/// `GET /v1/info`: what a client must know to talk to this model.
pub async fn info(State(state): State<Arc<AppState>>) -> Json<Value> {
    let bundle = state.bundle;
    let span = &bundle.config.span_nav;
    let vlm = &bundle.model.vlm.config;
    Json(json!({
        "model": {
            "name": "span-nav",
            "views": span.views,
            "occupancy": span.occupancy,
            "stop_output": span.action_head.stop,
            "goal_each_step": span.goal_each_step,
            "vlm": { "hidden": vlm.text.hidden_size, "layers": vlm.text.num_hidden_layers },
        },
        "cameras": state.robot.cameras,
        "grid": state.robot.grid,
        "waypoints": {
            "count": span.waypoints,
            "fields": ["x", "y", "yaw"],
            "units": ["m", "m", "rad"],
            "frame": "the robot at this step: x forward, y left, yaw counter-clockwise (REP-103)",
        },
        "tasks": [TaskKind::PointGoal, TaskKind::Urban, TaskKind::Vln],
        "goal_tasks": [TaskKind::PointGoal, TaskKind::Urban],
        "limits": {
            "max_body_bytes": state.config.max_body_bytes,
            "max_sessions": state.config.max_sessions,
            "idle_timeout_s": state.config.idle_timeout.as_secs_f64(),
            "request_timeout_s": state.config.request_timeout.as_secs_f64(),
            "workers": state.config.workers,
            "max_steps_per_session": state.config.max_steps_per_session,
        },
        "stop_distance": state.config.stop_distance,
        "compat": state.config.compat.as_ref().map(|(c, _)| c.route()),
    }))
}

/// `POST /v1/sessions`.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OpenSession {
    pub task: TaskKind,
    pub instruction: String,
    /// The goal in the robot frame (metres), for a step of a goal-conditioned task that gives
    /// none.
    #[serde(default)]
    pub goal: Option<[f64; 2]>,
    /// The cameras the client sends, by name: must be the model's (any order); checked here so
    /// that a client built for another robot is refused before its first step.
    #[serde(default)]
    pub cameras: Option<Vec<String>>,
    /// The history sampling's seed (0 when absent).
    #[serde(default)]
    pub seed: Option<u64>,
}

pub async fn open_session(
    State(state): State<Arc<AppState>>,
    Json(request): Json<OpenSession>,
) -> Result<impl IntoResponse, ApiError> {
    let instruction = request.instruction.trim();
    if instruction.is_empty() || instruction.chars().count() > MAX_INSTRUCTION {
        return Err(ApiError::unprocessable(
            "bad_instruction",
            format!(
                "`instruction`: expected 1 to {MAX_INSTRUCTION} characters, got {}",
                instruction.chars().count()
            ),
        ));
    }
    let goal = request.goal.map(|g| checked_goal(g, "goal")).transpose()?;
    goal_fits_task(request.task, goal)?;
    let names: Vec<&str> = state.robot.cameras.iter().map(|c| c.name.as_str()).collect();
    if let Some(cameras) = &request.cameras {
        let mut given: Vec<&str> = cameras.iter().map(String::as_str).collect();
        let mut wanted = names.clone();
        given.sort_unstable();
        wanted.sort_unstable();
        if given != wanted {
            return Err(ApiError::unprocessable(
                "bad_cameras",
                format!("`cameras`: the model sees cameras {names:?}; got {cameras:?}"),
            ));
        }
    }
    let spec = SessionSpec {
        task: request.task,
        instruction: instruction.to_owned(),
        goal,
        seed: request.seed.unwrap_or(0),
    };
    let session = open(&state, spec)?;
    let body = json!({
        "session": session.id,
        "task": session.spec.task,
        "cameras": names,
        "waypoints": state.bundle.config.span_nav.waypoints,
    });
    Ok((StatusCode::CREATED, Json(body)))
}

/// Opens a session of `spec` on `state`'s model.
pub fn open(state: &AppState, spec: SessionSpec) -> Result<Arc<crate::sessions::Session>, ApiError> {
    let prefix = state
        .bundle
        .tokenizer
        .encode(&model::span_nav::nav_prefix(&spec.instruction))
        .map_err(|e| ApiError::unprocessable("bad_instruction", e.message()))?;
    state.sessions.open(state.bundle, spec, prefix)
}

fn checked_goal(goal: [f64; 2], key: &str) -> Result<[f64; 2], ApiError> {
    if goal.iter().all(|v| v.is_finite() && v.abs() <= 1e4) {
        Ok(goal)
    } else {
        Err(ApiError::unprocessable(
            "bad_goal",
            format!("`{key}`: expected two finite numbers of metres, got {goal:?}"),
        ))
    }
}

fn goal_fits_task(task: TaskKind, goal: Option<[f64; 2]>) -> Result<(), ApiError> {
    if goal.is_some() && !task.is_goal_conditioned() {
        return Err(ApiError::unprocessable(
            "bad_goal",
            "`goal`: a vln session takes no goal; its instruction is the model's only cue",
        ));
    }
    Ok(())
}

/// `POST /v1/sessions/{id}/step`'s `json` part.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StepRequest {
    /// Grows from step to step of a session; a step whose `seq` is not newer than the last
    /// planned one is refused (409), so a retried or reordered request cannot plan twice.
    pub seq: u64,
    /// The goal in the robot frame at this step (metres), for point goal and urban.
    #[serde(default)]
    pub goal: Option<[f64; 2]>,
}

/// The step's query: `?occupancy=1` adds the decoded occupancy.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StepQuery {
    #[serde(default)]
    pub occupancy: Option<String>,
}

impl StepQuery {
    fn occupancy(&self) -> Result<bool, ApiError> {
        match self.occupancy.as_deref() {
            None | Some("0" | "false") => Ok(false),
            Some("1" | "true") => Ok(true),
            Some(other) => Err(ApiError::bad_request(
                "bad_query",
                format!("`occupancy`: expected 1 or 0, got {other:?}"),
            )),
        }
    }
}

#[derive(Debug, Serialize)]
pub struct StepReply {
    pub seq: u64,
    #[serde(flatten)]
    pub plan: PlanReply,
    /// The server's time for the step, from the request's arrival to the plan (milliseconds).
    pub latency_ms: f64,
}

pub async fn step(
    State(state): State<Arc<AppState>>,
    Path(id): Path<String>,
    Query(query): Query<StepQuery>,
    multipart: Multipart,
) -> Result<Json<StepReply>, ApiError> {
    let start = Instant::now();
    let with_occupancy = query.occupancy()?;
    let session = state.sessions.get(&id)?;
    let parts = read_parts(multipart).await?;
    let json = parts.json.ok_or_else(|| {
        ApiError::bad_request(
            "bad_multipart",
            "no `json` part; a step sends `{\"seq\": N, \"goal\"?: [x, y]}` in it",
        )
    })?;
    let request: StepRequest = serde_json::from_slice(&json)
        .map_err(|e| ApiError::bad_request("bad_json", format!("the `json` part: {e}")))?;
    let task = session.spec.task;
    let goal = request.goal.map(|g| checked_goal(g, "goal")).transpose()?.or(session.spec.goal);
    goal_fits_task(task, request.goal)?;
    let bundle = state.bundle;
    if goal.is_none() && task.is_goal_conditioned() && bundle.config.span_nav.goal_each_step {
        return Err(ApiError::unprocessable(
            "bad_goal",
            "`goal`: a step of a point-goal or urban session needs the goal in the robot frame (or the session's)",
        ));
    }
    let suffix = step_suffix(bundle, task, goal)?;
    let mut guard = session.state.clone().lock_owned().await;
    if let Some(last) = guard.last_seq.filter(|&last| request.seq <= last) {
        return Err(ApiError::new(
            StatusCode::CONFLICT,
            "stale_seq",
            format!("`seq` {} is not newer than the session's last step ({last})", request.seq),
        ));
    }
    let limit = state.config.max_steps_per_session;
    if guard.planner.steps() >= limit {
        return Err(ApiError::new(
            StatusCode::CONFLICT,
            "session_full",
            format!(
                "the session has taken {limit} steps, the server's limit (--max-steps-per-session); reset it or open another"
            ),
        ));
    }
    let cameras = state.robot.cameras.clone();
    let grid = (with_occupancy && bundle.config.span_nav.occupancy).then_some(state.robot.grid);
    let stop_distance = state.config.stop_distance;
    let seq = request.seq;
    let plan = on_worker(&state.workers, move || {
        let frames = camera_frames(&parts.files, &cameras)?;
        let plan = plan_step(bundle, &mut guard, &frames, &suffix, grid, stop_distance)?;
        guard.last_seq = Some(seq);
        Ok(plan)
    })
    .await?;
    Ok(Json(StepReply { seq, plan, latency_ms: start.elapsed().as_secs_f64() * 1e3 }))
}

/// `POST /v1/sessions/{id}/reset`: the session's history is cleared (a new episode with the same
/// instruction); its `seq` starts again.
pub async fn reset(
    State(state): State<Arc<AppState>>,
    Path(id): Path<String>,
) -> Result<Json<Value>, ApiError> {
    let session = state.sessions.get(&id)?;
    let mut guard = session.state.lock().await;
    guard.planner = session.new_planner(state.bundle);
    guard.last_seq = None;
    Ok(Json(json!({ "session": session.id, "steps": 0 })))
}

/// `DELETE /v1/sessions/{id}`.
pub async fn close_session(
    State(state): State<Arc<AppState>>,
    Path(id): Path<String>,
) -> Result<StatusCode, ApiError> {
    state.sessions.close(&id)?;
    Ok(StatusCode::NO_CONTENT)
}

pub async fn no_route(uri: axum::http::Uri) -> ApiError {
    ApiError::new(
        StatusCode::NOT_FOUND,
        "no_route",
        format!("no route {}; see GET /v1/info and docs/deployment.md", uri.path()),
    )
}
