//! SPAN-Nav served over HTTP (`crates/serve`) as a closed-loop policy (`eval closed-loop --policy
//! remote --url URL`): one server session per episode, each plan step's frames sent losslessly
//! (PNG) with the goal in the robot frame, so the records equal the in-process policy's.

use std::io::Cursor;
use std::time::Duration;

use anyhow::{Context, Result, bail};
use base64::Engine;
use base64::engine::general_purpose::STANDARD as BASE64;
use data::dataset::TaskKind;
use data::generate::PreparedScene;
use data::occupancy::OccupancyGrid;
use data::trajectory::Trajectory;
use data::{CameraSpec, GridSpec};
use serde::Deserialize;
use serde_json::{Value, json};

use super::episodes::EvalEpisode;
use super::policy::{Observation, Planned, Policy, episode_seed};

/// A step's reply, the fields this client reads.
#[derive(Debug, Deserialize)]
struct StepReply {
    waypoints: Vec<[f32; 3]>,
    stop: bool,
    stop_probability: Option<f32>,
    occupancy: Option<OccupancyReply>,
}

#[derive(Debug, Deserialize)]
struct OccupancyReply {
    grid: GridSpec,
    bits: String,
}

/// The multipart boundary of the step requests (never inside a PNG's bytes here: the parts are
/// delimited by it on a line of its own, and the server's parser checks each part's length).
const BOUNDARY: &str = "span-nav-remote-policy-boundary-7d1f";

/// The server's SPAN-Nav as a [`Policy`].
pub struct RemotePolicy {
    agent: ureq::Agent,
    url: String,
    token: Option<String>,
    cameras: Vec<CameraSpec>,
    /// The grid of the occupancy the server predicts (absent for a model without occupancy).
    grid: Option<GridSpec>,
    /// The open session's id, its task and the next step's `seq`.
    session: Option<(String, TaskKind, u64)>,
}

impl RemotePolicy {
    /// Connects to the server at `url` (`http://host:port`), whose model must predict `grid`
    /// (the data config's) if it predicts occupancy.
    pub fn connect(url: &str, token: Option<String>, grid: GridSpec) -> Result<Self> {
        let agent: ureq::Agent = ureq::Agent::config_builder()
            .timeout_global(Some(Duration::from_secs(120)))
            .http_status_as_error(false)
            .build()
            .into();
        let mut policy = Self {
            agent,
            url: url.trim_end_matches('/').to_owned(),
            token,
            cameras: vec![],
            grid: None,
            session: None,
        };
        let info = policy.call(policy.get("/v1/info").call(), 200)?;
        policy.cameras = serde_json::from_value(info["cameras"].clone()).context("/v1/info: `cameras`")?;
        let served: GridSpec = serde_json::from_value(info["grid"].clone()).context("/v1/info: `grid`")?;
        if info["model"]["occupancy"].as_bool() == Some(true) {
            if served != grid {
                bail!(
                    "{url}: the served model predicts occupancy on {served:?}, the data config's grid is {grid:?}"
                );
            }
            policy.grid = Some(served);
        }
        Ok(policy)
    }

    fn get(&self, path: &str) -> ureq::RequestBuilder<ureq::typestate::WithoutBody> {
        self.authorized(self.agent.get(format!("{}{path}", self.url)))
    }

    fn authorized<B>(&self, request: ureq::RequestBuilder<B>) -> ureq::RequestBuilder<B> {
        match &self.token {
            Some(token) => request.header("Authorization", format!("Bearer {token}")),
            None => request,
        }
    }

    /// Reads a response's JSON, failing with the server's error unless its status is `expected`.
    fn call(
        &self,
        response: Result<ureq::http::Response<ureq::Body>, ureq::Error>,
        expected: u16,
    ) -> Result<Value> {
        let mut response = response.with_context(|| format!("{}: the server does not answer", self.url))?;
        let status = response.status().as_u16();
        let text = response.body_mut().read_to_string().context("the server's reply")?;
        if status != expected {
            bail!("{}: HTTP {status}: {text}", self.url);
        }
        if text.is_empty() {
            Ok(Value::Null)
        } else {
            serde_json::from_str(&text).context("the server's reply is not JSON")
        }
    }

    fn close_session(&mut self) -> Result<()> {
        if let Some((id, ..)) = self.session.take() {
            let request = self.authorized(self.agent.delete(format!("{}/v1/sessions/{id}", self.url)));
            self.call(request.call(), 204)?;
        }
        Ok(())
    }

    /// The multipart body of a step: the `json` part, then one PNG per camera.
    fn step_body(&self, json: &Value, frames: &[image::RgbImage]) -> Result<Vec<u8>> {
        let mut body = Vec::new();
        let mut part = |name: &str, content_type: &str, bytes: &[u8]| {
            body.extend_from_slice(format!("--{BOUNDARY}\r\nContent-Disposition: form-data; name=\"{name}\"\r\nContent-Type: {content_type}\r\n\r\n").as_bytes());
            body.extend_from_slice(bytes);
            body.extend_from_slice(b"\r\n");
        };
        part("json", "application/json", json.to_string().as_bytes());
        if frames.len() != self.cameras.len() {
            bail!("{} frames for the served model's {} cameras", frames.len(), self.cameras.len());
        }
        for (frame, camera) in frames.iter().zip(&self.cameras) {
            let mut png = Cursor::new(Vec::new());
            frame.write_to(&mut png, image::ImageFormat::Png)?;
            part(&camera.name, "image/png", png.get_ref());
        }
        body.extend_from_slice(format!("--{BOUNDARY}--\r\n").as_bytes());
        Ok(body)
    }
}

impl Drop for RemotePolicy {
    fn drop(&mut self) {
        // Best effort: an unclosed session expires on the server anyway.
        let _ = self.close_session();
    }
}

impl Policy for RemotePolicy {
    fn name(&self) -> &'static str {
        "span-nav"
    }

    fn needs_frames(&self) -> bool {
        true
    }

    fn begin(&mut self, episode: &EvalEpisode, _scene: &PreparedScene) -> Result<()> {
        self.close_session()?;
        let body = json!({
            "task": episode.task,
            "instruction": episode.instruction,
            "seed": episode_seed(&episode.episode_id),
        });
        let request = self.authorized(self.agent.post(format!("{}/v1/sessions", self.url)));
        let reply = self.call(request.send_json(&body), 201)?;
        let id =
            reply["session"].as_str().context("POST /v1/sessions: no `session` in the reply")?.to_owned();
        self.session = Some((id, episode.task, 0));
        Ok(())
    }

    fn plan(&mut self, o: &Observation) -> Result<Planned> {
        let (id, task, seq) = self.session.clone().context("plan before begin")?;
        let goal = task.is_goal_conditioned().then(|| o.pose.inverse_transform_point(o.goal));
        let body = self.step_body(&json!({ "seq": seq, "goal": goal }), o.frames)?;
        let query = if self.grid.is_some() { "?occupancy=1" } else { "" };
        let request = self
            .authorized(self.agent.post(format!("{}/v1/sessions/{id}/step{query}", self.url)))
            .content_type(format!("multipart/form-data; boundary={BOUNDARY}"));
        let reply: StepReply =
            serde_json::from_value(self.call(request.send(&body[..]), 200)?).context("the step's reply")?;
        self.session = Some((id, task, seq + 1));
        let occupancy = match (self.grid, reply.occupancy) {
            (Some(grid), Some(o)) if o.grid == grid => {
                let bits = BASE64.decode(o.bits.as_bytes()).context("the occupancy's bits")?;
                Some(OccupancyGrid::from_packed(grid, bits)?)
            }
            (Some(_), _) => bail!("the step's reply has no occupancy on the data config's grid"),
            (None, _) => None,
        };
        let stop = reply.stop_probability.map(|_| reply.stop);
        Ok(Planned { trajectory: Trajectory::from_rows(&reply.waypoints), occupancy, stop })
    }
}
