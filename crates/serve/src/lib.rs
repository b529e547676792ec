//! `serve`: SPAN-Nav planning sessions over HTTP from an export bundle, the paper's
//! robot-to-server deployment (docs/deployment.md has the routes and their payloads).
//!
//! A robot opens a session with its task and instruction, then sends only the current frames of
//! each step; the session's history lives on the server. Steps of one session run in order
//! (`seq` must grow), steps of different sessions run in parallel on a bounded pool of blocking
//! workers that share the one model. Every limit (body size, image size, session cap, idle
//! expiry, request timeout) answers with a 4xx or 503 and a JSON error.

pub mod compat;
pub mod discrete;
mod error;
mod frames;
mod middleware;
pub mod plan;
mod routes;
mod sessions;

use std::sync::Arc;
use std::time::Duration;

use axum::Router;
use axum::extract::DefaultBodyLimit;
use axum::routing::{get, post};
use model::span_nav::{Bundle, Robot};
use tokio::sync::Semaphore;

pub use compat::Compat;
pub use error::ApiError;
pub use sessions::{SessionSpec, Sessions};

/// The server's limits and options (the command line's flags).
#[derive(Debug, Clone)]
pub struct ServerConfig {
    /// The largest request body accepted (bytes).
    pub max_body_bytes: usize,
    /// Sessions open at once.
    pub max_sessions: usize,
    /// A session without a request for this long is closed.
    pub idle_timeout: Duration,
    /// A request not answered within this is refused with 503 (a step still running then
    /// finishes, and its history stays with the session).
    pub request_timeout: Duration,
    /// Steps planned at once (blocking workers sharing the model).
    pub workers: usize,
    /// Steps a session takes before it must be reset: its history, and each step's cost, grow
    /// with every step.
    pub max_steps_per_session: usize,
    /// Without a stop output, a plan whose last waypoint is closer than this (metres) is a stop.
    pub stop_distance: f64,
    /// With a token, every route but `/healthz` needs `Authorization: Bearer <token>`.
    pub token: Option<String>,
    /// A peer's route served besides the native ones, with the instruction its clients assume.
    pub compat: Option<(Compat, String)>,
}

impl Default for ServerConfig {
    fn default() -> Self {
        Self {
            max_body_bytes: 16 << 20,
            max_sessions: 64,
            idle_timeout: Duration::from_secs(600),
            request_timeout: Duration::from_secs(30),
            workers: 2,
            max_steps_per_session: 2000,
            stop_distance: 0.25,
            token: None,
            compat: None,
        }
    }
}

/// What every handler shares.
pub struct AppState {
    /// The model, loaded once for the server's lifetime.
    pub bundle: &'static Bundle,
    pub robot: Robot,
    pub config: ServerConfig,
    pub sessions: Sessions,
    /// One permit per worker.
    pub workers: Arc<Semaphore>,
    /// The compatibility route's one session (its clients know of no other).
    pub compat_session: tokio::sync::Mutex<Option<Arc<sessions::Session>>>,
}

impl AppState {
    /// The state of a server for `bundle`, which must record its robot (bundles exported since
    /// the robot was recorded do).
    pub fn new(bundle: &'static Bundle, config: ServerConfig) -> anyhow::Result<Self> {
        let Some(robot) = bundle.config.robot.clone() else {
            anyhow::bail!(
                "the bundle does not record its robot's cameras and grid (it predates them); export it again with `train export`"
            );
        };
        data::config::require_counts(&[
            ("--workers", config.workers),
            ("--max-sessions", config.max_sessions),
            ("--max-steps-per-session", config.max_steps_per_session),
        ])
        .map_err(|e| anyhow::anyhow!("{e}"))?;
        Ok(Self {
            bundle,
            robot,
            sessions: Sessions::new(config.max_sessions, config.idle_timeout),
            workers: Arc::new(Semaphore::new(config.workers)),
            compat_session: tokio::sync::Mutex::new(None),
            config,
        })
    }
}

/// The server's routes with their limits, authentication and request log.
pub fn router(state: Arc<AppState>) -> Router {
    let mut app = Router::new()
        .route("/healthz", get(routes::healthz))
        .route("/v1/info", get(routes::info))
        .route("/v1/sessions", post(routes::open_session))
        .route("/v1/sessions/{id}", axum::routing::delete(routes::close_session))
        .route("/v1/sessions/{id}/step", post(routes::step))
        .route("/v1/sessions/{id}/reset", post(routes::reset));
    if let Some((compat, _)) = &state.config.compat {
        app = app.route(compat.route(), post(compat::step));
    }
    app.fallback(routes::no_route)
        .layer(axum::middleware::from_fn_with_state(state.clone(), middleware::authorize))
        .layer(axum::middleware::from_fn_with_state(state.clone(), middleware::time_limit))
        // One body limit, tower-http's, for every route and for bodies with or without a length
        // (axum's own on top would wrap a chunked body's overflow twice, which its multipart
        // extractor then answers with 500).
        .layer(DefaultBodyLimit::disable())
        .layer(tower_http::limit::RequestBodyLimitLayer::new(state.config.max_body_bytes))
        .layer(axum::middleware::from_fn(middleware::json_errors))
        .layer(tower_http::catch_panic::CatchPanicLayer::custom(middleware::panic_response))
        .layer(axum::middleware::from_fn(middleware::log))
        .with_state(state)
}

/// Closes idle sessions every second until the server stops.
pub async fn expire_idle_sessions(state: Arc<AppState>) {
    let mut tick = tokio::time::interval(Duration::from_secs(1));
    loop {
        tick.tick().await;
        let closed = state.sessions.expire(std::time::Instant::now());
        if closed > 0 {
            tracing::info!(closed, open = state.sessions.len(), "idle sessions expired");
        }
    }
}
