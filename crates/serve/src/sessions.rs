//! The planning sessions: each holds its own `PlannerSession` (the history lives on the server),
//! takes its steps one at a time, and is removed on `DELETE`, on idle expiry or at shutdown.

use std::collections::HashMap;
use std::collections::hash_map::RandomState;
use std::hash::{BuildHasher, Hasher};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use data::dataset::TaskKind;
use model::span_nav::{Bundle, PlannerSession};
use tokio::sync::Mutex as AsyncMutex;

use crate::error::ApiError;

/// What a session was opened with.
#[derive(Debug, Clone, PartialEq)]
pub struct SessionSpec {
    pub task: TaskKind,
    pub instruction: String,
    /// The goal in the robot frame (metres), used by a step that gives none.
    pub goal: Option<[f64; 2]>,
    /// The seed of the history sampling (`history::sample_history`): equal seeds and frames give
    /// equal plans.
    pub seed: u64,
}

/// A session's planner state, locked for the length of a step.
pub struct SessionState {
    pub planner: PlannerSession<'static>,
    /// The `seq` of the last step that planned; a step must give a larger one.
    pub last_seq: Option<u64>,
}

/// One planning session.
pub struct Session {
    pub id: String,
    pub spec: SessionSpec,
    /// The prompt's prefix (the instruction), tokenised once.
    prefix: Vec<u32>,
    pub state: Arc<AsyncMutex<SessionState>>,
    last_used: Mutex<Instant>,
}

impl Session {
    /// A fresh planner for this session (at creation and on reset).
    pub fn new_planner(&self, bundle: &'static Bundle) -> PlannerSession<'static> {
        PlannerSession::new(&bundle.model, self.prefix.clone(), self.spec.seed)
    }

    fn touch(&self) {
        *self.last_used.lock().expect("the clock lock is never held across a panic") = Instant::now();
    }

    fn idle_for(&self, now: Instant) -> Duration {
        now.saturating_duration_since(
            *self.last_used.lock().expect("the clock lock is never held across a panic"),
        )
    }
}

/// Every open session, at most `cap`, each removed after `idle` without a request.
pub struct Sessions {
    map: Mutex<HashMap<String, Arc<Session>>>,
    pub cap: usize,
    pub idle: Duration,
    ids: IdSource,
}

impl Sessions {
    pub fn new(cap: usize, idle: Duration) -> Self {
        Self { map: Mutex::new(HashMap::new()), cap, idle, ids: IdSource::new() }
    }

    fn map(&self) -> std::sync::MutexGuard<'_, HashMap<String, Arc<Session>>> {
        self.map.lock().expect("the session map's lock is never held across a panic")
    }

    /// Opens a session; refused with 503 when `cap` sessions are open.
    pub fn open(
        &self,
        bundle: &'static Bundle,
        spec: SessionSpec,
        prefix: Vec<u32>,
    ) -> Result<Arc<Session>, ApiError> {
        let mut map = self.map();
        if map.len() >= self.cap {
            return Err(ApiError::unavailable(
                "session_cap",
                format!(
                    "{} sessions are open, the server's cap (--max-sessions); delete one or wait {} s for idle ones to expire",
                    map.len(),
                    self.idle.as_secs()
                ),
            ));
        }
        let id = self.ids.next();
        let planner = PlannerSession::new(&bundle.model, prefix.clone(), spec.seed);
        let session = Arc::new(Session {
            id: id.clone(),
            spec,
            prefix,
            state: Arc::new(AsyncMutex::new(SessionState { planner, last_seq: None })),
            last_used: Mutex::new(Instant::now()),
        });
        map.insert(id, session.clone());
        Ok(session)
    }

    /// The session `id` (404 when it is not open), its idle clock restarted.
    pub fn get(&self, id: &str) -> Result<Arc<Session>, ApiError> {
        let session = self.map().get(id).cloned().ok_or_else(|| not_found(id))?;
        session.touch();
        Ok(session)
    }

    /// Closes the session `id` (404 when it is not open). A step in flight finishes first.
    pub fn close(&self, id: &str) -> Result<(), ApiError> {
        self.map().remove(id).map(drop).ok_or_else(|| not_found(id))
    }

    /// Closes every session idle for longer than `idle` at `now` whose state no step holds;
    /// returns how many it closed.
    pub fn expire(&self, now: Instant) -> usize {
        let mut map = self.map();
        let before = map.len();
        map.retain(|_, s| s.idle_for(now) <= self.idle || s.state.try_lock().is_err());
        before - map.len()
    }

    pub fn len(&self) -> usize {
        self.map().len()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

fn not_found(id: &str) -> ApiError {
    ApiError::new(
        axum::http::StatusCode::NOT_FOUND,
        "unknown_session",
        format!("no open session `{id}` (closed, expired, or never opened); open one with POST /v1/sessions"),
    )
}

/// Session ids: 128 random bits as hex, from the OS-seeded hasher keys of the standard library
/// and a counter, so that ids are neither guessable nor repeated.
struct IdSource {
    keys: RandomState,
    counter: AtomicU64,
}

impl IdSource {
    fn new() -> Self {
        Self { keys: RandomState::new(), counter: AtomicU64::new(0) }
    }

    fn next(&self) -> String {
        let n = self.counter.fetch_add(1, Ordering::Relaxed);
        let word = |salt: u64| {
            let mut h = self.keys.build_hasher();
            h.write_u64(n);
            h.write_u64(salt);
            h.finish()
        };
        format!("{:016x}{:016x}", word(1), word(2))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ids_are_distinct_and_128_bits_of_hex() {
        let ids = IdSource::new();
        let all: std::collections::HashSet<String> = (0..1000).map(|_| ids.next()).collect();
        assert_eq!(all.len(), 1000);
        assert!(all.iter().all(|id| id.len() == 32 && id.chars().all(|c| c.is_ascii_hexdigit())));
    }
}
