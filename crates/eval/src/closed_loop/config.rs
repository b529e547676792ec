//! `ClosedLoopConfig` (`configs/eval/*.toml`): which worlds are evaluated and the harness's rules.

use std::path::PathBuf;

use data::config::{Invalid, Validate, require_positive_all};
use serde::{Deserialize, Serialize};

use crate::episodes::DEFAULT_SUCCESS_DISTANCE;

/// The harness's stop rule (shared with the server).
pub use data::trajectory::plan_stops;

/// The success distance per task, metres (VLN-CE's 3 m by default).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SuccessDistance {
    pub pointgoal: f64,
    pub vln: f64,
    pub urban: f64,
}

impl Default for SuccessDistance {
    fn default() -> Self {
        Self {
            pointgoal: DEFAULT_SUCCESS_DISTANCE,
            vln: DEFAULT_SUCCESS_DISTANCE,
            urban: DEFAULT_SUCCESS_DISTANCE,
        }
    }
}

/// How the closed-loop benchmark runs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ClosedLoopConfig {
    /// The data config (`data generate --config`) whose scenes are evaluated: the episodes of a
    /// split are drawn exactly as the dataset's, so `test` holds only unseen scenes. Relative
    /// paths are taken from the working directory.
    pub data: PathBuf,
    /// An episode ends after this many plans at most, as a multiple of the expert's plans.
    pub step_limit_factor: f64,
    /// ... and at least this many plans.
    pub min_step_limit: usize,
    /// The policy stops when the last waypoint of its plan is closer than this to the robot,
    /// metres (by default the data's waypoint spacing: a plan that ends within one spacing).
    pub stop_distance: f64,
    /// The path-following controller steers toward the plan's point this far ahead, metres.
    pub lookahead: f64,
    /// A control step that ends with a pedestrian closer than this to the robot's body is a
    /// social violation (SNS), metres.
    pub personal_space: f64,
    pub success_distance: SuccessDistance,
}

impl ClosedLoopConfig {
    /// The default `stop_distance`: the data's default waypoint spacing, metres.
    pub const DEFAULT_STOP_DISTANCE: f64 = 0.25;
}

impl Default for ClosedLoopConfig {
    fn default() -> Self {
        Self {
            data: PathBuf::from("configs/data/tiny.toml"),
            step_limit_factor: 3.0,
            min_step_limit: 20,
            stop_distance: Self::DEFAULT_STOP_DISTANCE,
            lookahead: 0.4,
            personal_space: 0.3,
            success_distance: SuccessDistance::default(),
        }
    }
}

impl Validate for ClosedLoopConfig {
    fn validate(&self) -> Result<(), Invalid> {
        require_positive_all(&[
            ("step_limit_factor", self.step_limit_factor),
            ("stop_distance", self.stop_distance),
            ("lookahead", self.lookahead),
            ("personal_space", self.personal_space),
            ("success_distance.pointgoal", self.success_distance.pointgoal),
            ("success_distance.vln", self.success_distance.vln),
            ("success_distance.urban", self.success_distance.urban),
        ])?;
        if self.min_step_limit == 0 {
            return Err(Invalid::new("min_step_limit", "must be at least 1"));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use std::path::Path;

    use data::config::parse_toml;

    use super::*;

    #[test]
    fn unknown_keys_and_bad_values_are_named() {
        let origin = Path::new("eval.toml");
        let e = parse_toml::<ClosedLoopConfig>("stop_distanse = 0.1", origin).unwrap_err().to_string();
        assert!(e.contains("eval.toml") && e.contains("stop_distanse"), "{e}");
        let e =
            parse_toml::<ClosedLoopConfig>("[success_distance]\nvln = -1.0", origin).unwrap_err().to_string();
        assert!(e.contains("success_distance.vln"), "{e}");
        let c = parse_toml::<ClosedLoopConfig>("[success_distance]\nvln = 1.0", origin).unwrap();
        assert_eq!((c.success_distance.vln, c.success_distance.urban), (1.0, 3.0));
    }
}
