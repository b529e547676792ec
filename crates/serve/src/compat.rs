//! Routes that answer the peers' robot clients unchanged (`--compat`), so that a robot running
//! them can switch servers:
//!
//! - `streamvln`: `POST /eval_vln` as StreamVLN's `realworld/go2_vln_client.py` calls it: a
//!   multipart `image` (JPEG whose pixels are BGR, the client's cv2 order) and a `json` field
//!   `{"reset": bool}`; the reply is `{"action": [ids]}`, VLN-CE's discrete actions (0 stop,
//!   1 forward 0.25 m, 2 left 15°, 3 right 15°).
//! - `internnav`: `POST /eval_dual` as InternNav's `scripts/realworld/http_internvla_client.py`
//!   calls it: a multipart `image` (RGB JPEG), a `depth` PNG (accepted, unused: SPAN-Nav plans
//!   from RGB) and a `json` field `{"reset": bool, "idx": int}`; the reply is
//!   `{"trajectory": [[x, y], ...]}` (33 points from the robot, metres, robot frame) or
//!   `{"discrete_action": [0]}` for a stop.
//!
//! Those clients know of one episode at a time and send no instruction: the route keeps one
//! session, opened with the server's `--instruction` on the first request and on every
//! `reset`. Frames of any size up to 4096 pixels a side are resized to
//! the model's camera.

use std::sync::Arc;

use axum::Json;
use axum::extract::{Multipart, State};
use data::dataset::TaskKind;
use serde::Deserialize;
use serde_json::{Value, json};

use crate::AppState;
use crate::discrete::{ACTIONS_PER_REPLY, ActionSizes, STOP, dense_path, discrete_actions};
use crate::error::ApiError;
use crate::frames::{Fit, decode_frame, read_parts};
use crate::plan::{on_worker, plan_step, step_suffix};
use crate::routes::open;
use crate::sessions::SessionSpec;

/// A peer whose robot client the server can answer.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Compat {
    Streamvln,
    Internnav,
}

/// InternNav's trajectory: 32 predicted steps after the robot's own position.
const INTERNNAV_POINTS: usize = 33;
/// The largest frame side a compatibility client may send.
const MAX_SIDE: u32 = 4096;

impl Compat {
    pub fn route(self) -> &'static str {
        match self {
            Compat::Streamvln => "/eval_vln",
            Compat::Internnav => "/eval_dual",
        }
    }
}

/// The `json` field both clients send.
#[derive(Debug, Deserialize)]
struct CompatRequest {
    #[serde(default)]
    reset: bool,
    /// InternNav's request counter (unused, as by its own server).
    #[serde(default, rename = "idx")]
    _idx: Option<i64>,
}

pub async fn step(State(state): State<Arc<AppState>>, multipart: Multipart) -> Result<Json<Value>, ApiError> {
    let Some((compat, instruction)) = state.config.compat.clone() else {
        return Err(ApiError::internal("a compatibility route without --compat"));
    };
    let parts = read_parts(multipart).await?;
    let request: CompatRequest = match &parts.json {
        Some(bytes) => serde_json::from_slice(bytes)
            .map_err(|e| ApiError::bad_request("bad_json", format!("the `json` field: {e}")))?,
        None => {
            return Err(ApiError::bad_request(
                "bad_multipart",
                "no `json` field; expected {\"reset\": bool}",
            ));
        }
    };
    let image = parts.files.get("image").cloned().ok_or_else(|| {
        ApiError::bad_request("bad_multipart", "no `image` part (a JPEG of the robot's camera)")
    })?;
    if state.robot.cameras.len() != 1 {
        return Err(ApiError::unprocessable(
            "bad_cameras",
            format!(
                "the {} route sends one camera; this model sees {}",
                compat.route(),
                state.robot.cameras.len()
            ),
        ));
    }
    let session = {
        let mut current = state.compat_session.lock().await;
        match current.as_ref() {
            Some(session) if !request.reset && state.sessions.get(&session.id).is_ok() => session.clone(),
            _ => {
                if let Some(old) = current.take() {
                    let _ = state.sessions.close(&old.id);
                }
                let spec = SessionSpec {
                    task: TaskKind::Vln,
                    instruction: instruction.clone(),
                    goal: None,
                    seed: 0,
                };
                let session = open(&state, spec)?;
                *current = Some(session.clone());
                session
            }
        }
    };
    let bundle = state.bundle;
    let suffix = step_suffix(bundle, TaskKind::Vln, None)?;
    let mut guard = session.state.clone().lock_owned().await;
    let camera = state.robot.cameras[0].clone();
    let stop_distance = state.config.stop_distance;
    let swap = compat == Compat::Streamvln;
    let plan = on_worker(&state.workers, move || {
        let frame = decode_frame("image", &image, &camera, Fit::Resize { max: MAX_SIDE }, swap)?;
        plan_step(bundle, &mut guard, &[frame], &suffix, None, stop_distance)
    })
    .await?;
    Ok(Json(match compat {
        Compat::Streamvln => {
            json!({ "action": discrete_actions(&plan.waypoints, plan.stop, ActionSizes::default(), ACTIONS_PER_REPLY) })
        }
        Compat::Internnav if plan.stop => json!({ "discrete_action": [STOP] }),
        Compat::Internnav => json!({ "trajectory": dense_path(&plan.waypoints, INTERNNAV_POINTS) }),
    }))
}
