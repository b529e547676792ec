//! `manifest.json`: what a dataset holds and how to read it.

use std::collections::BTreeMap;
use std::path::Path;

use serde::{Deserialize, Serialize};

use super::error::{DatasetError, Location};
use crate::camera::{CameraSpec, validate_cameras};
use crate::config::{Invalid, Validate};
use crate::grid::GridSpec;

/// Value of the manifest's `format` field.
pub const FORMAT_NAME: &str = "span-nav-dataset";
/// The format version this build writes (2: with per-frame depth).
pub const FORMAT_VERSION: u32 = 2;
/// The format versions this build reads: 1 (no depth) and 2.
pub const READABLE_VERSIONS: [u32; 2] = [1, 2];
/// The first format version whose records may carry depth.
pub const DEPTH_VERSION: u32 = 2;

/// Who made the dataset.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Generator {
    pub name: String,
    pub seed: u64,
}

/// Number of records of each kind.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Counts {
    pub episodes: u64,
    pub steps: u64,
    /// Frame files written (one per camera per step, plus QA-only frames).
    pub frames: u64,
    /// Depth image files written under `depth/` (one per camera per step with depth); absent
    /// (0) in version 1, which has no depth.
    #[serde(default)]
    pub depth: u64,
    pub occupancy_samples: u64,
    pub qa: u64,
}

/// Number of records of each kind in one split.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SplitCounts {
    pub episodes: u64,
    pub steps: u64,
    pub qa: u64,
}

/// Where the occupancy lives, relative to the dataset directory.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OccupancyFiles {
    pub index: String,
    pub shards: Vec<String>,
}

/// Where the steps' poses, and so the ground-truth trajectories, come from.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PoseSource {
    /// Recorded or simulated poses (the generator, a robot's log).
    #[default]
    Recorded,
    /// Integrated from discrete actions (forward, turn) of fixed size, as VLN-CE-style datasets
    /// give them: exact only where the actions were executed exactly (`data import streamvln`).
    IntegratedFromActions,
}

impl PoseSource {
    fn is_recorded(&self) -> bool {
        *self == Self::Recorded
    }
}

/// The parsed `manifest.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Manifest {
    pub format: String,
    pub version: u32,
    pub generator: Generator,
    pub grid: GridSpec,
    pub cameras: Vec<CameraSpec>,
    /// `M`: waypoints in every ground-truth trajectory.
    pub trajectory_waypoints: usize,
    pub counts: Counts,
    /// Split name → its counts. Every record names one of these splits.
    pub splits: BTreeMap<String, SplitCounts>,
    pub occupancy: OccupancyFiles,
    /// Where the poses come from; absent (recorded) in most datasets.
    #[serde(default, skip_serializing_if = "PoseSource::is_recorded")]
    pub poses: PoseSource,
}

impl Manifest {
    /// Reads and checks a manifest: format name and version first, then every field.
    pub fn load(path: &Path) -> Result<Self, DatasetError> {
        let text = std::fs::read_to_string(path).map_err(|e| DatasetError::io(path, e))?;
        // Check the version before the full structure, so a future format gets a version error
        // rather than a confusing field error.
        let probe: serde_json::Value = serde_json::from_str(&text)
            .map_err(|e| DatasetError::invalid(path, Location::File, format!("malformed JSON: {e}")))?;
        let format = probe.get("format").and_then(|v| v.as_str());
        if format != Some(FORMAT_NAME) {
            return Err(DatasetError::invalid(
                path,
                Location::File,
                format!("`format` is {format:?}; expected {FORMAT_NAME:?}"),
            ));
        }
        match probe.get("version").and_then(|v| v.as_u64()) {
            Some(v) if READABLE_VERSIONS.iter().any(|&r| u64::from(r) == v) => {}
            other => {
                return Err(DatasetError::invalid(
                    path,
                    Location::File,
                    format!(
                        "unknown format version {other:?}; this build reads versions {}",
                        readable_versions()
                    ),
                ));
            }
        }
        let manifest: Manifest = serde_json::from_value(probe)
            .map_err(|e| DatasetError::invalid(path, Location::File, format!("malformed manifest: {e}")))?;
        manifest.validate().map_err(|e| DatasetError::invalid(path, Location::File, e.to_string()))?;
        Ok(manifest)
    }

    /// Whether this dataset's records may carry depth (format version 2 and later).
    pub fn has_depth_format(&self) -> bool {
        self.version >= DEPTH_VERSION
    }
}

/// `1 and 2`: the readable versions, for messages.
fn readable_versions() -> String {
    let names: Vec<String> = READABLE_VERSIONS.iter().map(u32::to_string).collect();
    match names.split_last() {
        Some((last, [])) => last.clone(),
        Some((last, rest)) => format!("{} and {last}", rest.join(", ")),
        None => String::new(),
    }
}

impl Validate for Manifest {
    fn validate(&self) -> Result<(), Invalid> {
        if !self.has_depth_format() && self.counts.depth != 0 {
            return Err(Invalid::new(
                "counts.depth",
                format!(
                    "is {}, but a version-{} dataset has no depth (depth needs version {DEPTH_VERSION})",
                    self.counts.depth, self.version
                ),
            ));
        }
        self.grid.validate().map_err(|e| e.within("grid"))?;
        validate_cameras(&self.cameras)?;
        if self.trajectory_waypoints == 0 {
            return Err(Invalid::new("trajectory_waypoints", "expected at least 1"));
        }
        if self.splits.is_empty() {
            return Err(Invalid::new("splits", "expected at least one split"));
        }
        for name in self.splits.keys() {
            if !super::records::is_safe_name(name) {
                return Err(Invalid::new("splits", format!("split name {name:?} is not [A-Za-z0-9_-.]")));
            }
        }
        let sums = self.splits.values().fold(SplitCounts::default(), |a, s| SplitCounts {
            episodes: a.episodes + s.episodes,
            steps: a.steps + s.steps,
            qa: a.qa + s.qa,
        });
        let totals =
            SplitCounts { episodes: self.counts.episodes, steps: self.counts.steps, qa: self.counts.qa };
        if sums != totals {
            return Err(Invalid::new(
                "splits",
                format!("split counts add up to {sums:?}, counts say {totals:?}"),
            ));
        }
        for path in std::iter::once(&self.occupancy.index).chain(&self.occupancy.shards) {
            if !super::records::is_relative_inside(path) {
                return Err(Invalid::new(
                    "occupancy",
                    format!("{path:?} is not a relative path inside the dataset"),
                ));
            }
        }
        Ok(())
    }
}
