//! The `eval metrics` input: JSON Lines, one episode per line (blank lines skipped):
//! `episode_id`, `reference_path` `[[x, y], …]`, `agent_path` `[[x, y], …]`, `stopped`, and
//! optionally `geodesic_start_distance` (m; the straight line from the agent's start to the goal
//! when absent), `collisions`, `social_violations` (counts) and `success_distance` (m, default 3).
//! Unknown keys are allowed (closed-loop records add `task` and `scene_id`).

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::metrics::{Episode, EpisodeMetrics, Point};

/// VLN-CE's success distance.
pub const DEFAULT_SUCCESS_DISTANCE: f64 = 3.0;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeRecord {
    pub episode_id: String,
    pub reference_path: Vec<Point>,
    pub agent_path: Vec<Point>,
    pub stopped: bool,
    #[serde(default)]
    pub geodesic_start_distance: Option<f64>,
    #[serde(default)]
    pub collisions: u64,
    #[serde(default)]
    pub social_violations: u64,
    #[serde(default)]
    pub success_distance: Option<f64>,
}

/// A line that is not a valid episode.
#[derive(Debug, thiserror::Error)]
pub enum EpisodesError {
    #[error("{}: {source}", path.display())]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{}: line {line}: {message}", path.display())]
    Line { path: PathBuf, line: usize, message: String },
}

impl EpisodeRecord {
    /// What is wrong with the record, if anything.
    pub fn problem(&self) -> Option<String> {
        if self.reference_path.is_empty() {
            return Some("`reference_path` needs at least one point (its last is the goal)".into());
        }
        if self.agent_path.is_empty() {
            return Some("`agent_path` needs at least one point".into());
        }
        let finite = |p: &Point| p[0].is_finite() && p[1].is_finite();
        if !self.reference_path.iter().chain(&self.agent_path).all(finite) {
            return Some("path coordinates must be finite numbers".into());
        }
        if let Some(d) = self.geodesic_start_distance.filter(|d| !(d.is_finite() && *d >= 0.0)) {
            return Some(format!("`geodesic_start_distance` must be a finite distance ≥ 0, got {d}"));
        }
        if let Some(d) = self.success_distance.filter(|d| !(d.is_finite() && *d > 0.0)) {
            return Some(format!("`success_distance` must be a finite distance > 0, got {d}"));
        }
        None
    }

    pub fn metrics(&self) -> EpisodeMetrics {
        let goal = *self.reference_path.last().expect("checked non-empty");
        let start = self.agent_path[0];
        let straight = (start[0] - goal[0]).hypot(start[1] - goal[1]);
        Episode {
            episode_id: &self.episode_id,
            reference_path: &self.reference_path,
            agent_path: &self.agent_path,
            stopped: self.stopped,
            start_distance: self.geodesic_start_distance.unwrap_or(straight),
            collisions: self.collisions,
            social_violations: self.social_violations,
            success_distance: self.success_distance.unwrap_or(DEFAULT_SUCCESS_DISTANCE),
        }
        .metrics()
    }
}

/// Reads and checks every episode of `path`; the first bad line is an error naming it.
pub fn read_episodes(path: &Path) -> Result<Vec<EpisodeRecord>, EpisodesError> {
    let text = std::fs::read_to_string(path)
        .map_err(|source| EpisodesError::Io { path: path.to_owned(), source })?;
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let bad = |message: String| EpisodesError::Line { path: path.to_owned(), line: i + 1, message };
        let record: EpisodeRecord = serde_json::from_str(line).map_err(|e| bad(e.to_string()))?;
        if let Some(message) = record.problem() {
            return Err(bad(format!("episode `{}`: {message}", record.episode_id)));
        }
        out.push(record);
    }
    if out.is_empty() {
        return Err(EpisodesError::Line { path: path.to_owned(), line: 0, message: "no episodes".into() });
    }
    Ok(out)
}
