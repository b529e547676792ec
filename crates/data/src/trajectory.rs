//! `Trajectory`: `M` waypoints `(x, y, θ)` in the robot frame at the current step, each a
//! displacement in metres and a heading change in radians (the paper's `T_t = {a_{t,m}}`).
//!
//! The heading change is the robot's accumulated turning along the path, not wrapped to
//! `(−π, π]`: a path that turns 190° to the left ends at `θ ≈ 3.32`, not `−2.97`. So `θ`
//! varies continuously with the path, and a path on the left never gets the negative heading
//! of one on the right, which a regression on `(x, y, θ)` could not learn.

use serde::{Deserialize, Serialize};

use crate::pose::{Pose2, wrap_angle};

/// One waypoint of a trajectory, relative to the robot's pose at the current step.
/// Serialised as `[x, y, theta]`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(from = "[f64; 3]", into = "[f64; 3]")]
pub struct Waypoint {
    pub x: f64,
    pub y: f64,
    pub theta: f64,
}

impl From<[f64; 3]> for Waypoint {
    fn from([x, y, theta]: [f64; 3]) -> Self {
        Self { x, y, theta }
    }
}

impl From<Waypoint> for [f64; 3] {
    fn from(w: Waypoint) -> Self {
        [w.x, w.y, w.theta]
    }
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TrajectoryError {
    #[error("the path is empty; expected at least one pose")]
    EmptyPath,
    #[error("path pose {index} is not finite: {pose:?}")]
    NonFinite { index: usize, pose: Pose2 },
    #[error("waypoint spacing must be a finite number > 0 m, got {0}")]
    Spacing(f64),
    #[error("a trajectory needs at least one waypoint")]
    NoWaypoints,
}

/// `M` waypoints relative to a pose.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(transparent)]
pub struct Trajectory {
    pub waypoints: Vec<Waypoint>,
}

/// The plans' stop rule where a policy makes no stop decision of its own: a plan stops when its
/// last waypoint (`[x, y]` in the robot frame, metres) lies closer than `stop_distance` to the
/// robot; a plan without waypoints stops. The closed loop, the open loop and the server share it.
pub fn plan_stops(last_waypoint: Option<[f64; 2]>, stop_distance: f64) -> bool {
    last_waypoint.map_or(0.0, |[x, y]| x.hypot(y)) < stop_distance
}

impl Trajectory {
    /// A model's plan rows `[x, y, θ]` (`f32`, the robot frame) as a trajectory.
    pub fn from_rows(rows: &[[f32; 3]]) -> Self {
        let waypoints =
            rows.iter().map(|&[x, y, t]| Waypoint { x: x.into(), y: y.into(), theta: t.into() }).collect();
        Self { waypoints }
    }

    /// Resamples a world-frame `path` at a fixed arc-length `spacing` (metres) and expresses the
    /// result relative to `origin`.
    ///
    /// Waypoint `m` (1-based, `m = 1..=count`) lies at arc length `m · spacing` along the path
    /// measured from `path[0]`; its position is interpolated linearly on the path's segments and
    /// its heading along the shortest arc between the segment's end headings, accumulated from
    /// `origin`'s heading (the first pose turns the shortest way from it). A path shorter than
    /// `count · spacing` is padded with its last pose: the robot stops there.
    pub fn from_world_path(
        origin: &Pose2,
        path: &[Pose2],
        spacing: f64,
        count: usize,
    ) -> Result<Self, TrajectoryError> {
        if !(spacing.is_finite() && spacing > 0.0) {
            return Err(TrajectoryError::Spacing(spacing));
        }
        if count == 0 {
            return Err(TrajectoryError::NoWaypoints);
        }
        let Some(last) = path.last() else { return Err(TrajectoryError::EmptyPath) };
        if let Some((index, pose)) = path.iter().enumerate().find(|(_, p)| !p.is_finite()) {
            return Err(TrajectoryError::NonFinite { index, pose: *pose });
        }
        // Each path pose's heading relative to `origin`, unwrapped along the path.
        let mut turned = Vec::with_capacity(path.len());
        let mut previous = origin.yaw;
        let mut total = 0.0;
        for pose in path {
            total += wrap_angle(pose.yaw - previous);
            previous = pose.yaw;
            turned.push(total);
        }
        let mut waypoints = Vec::with_capacity(count);
        let mut segment = 0; // path[segment] → path[segment + 1] holds the next target
        let mut travelled = 0.0; // arc length at path[segment]
        for m in 1..=count {
            let target = m as f64 * spacing;
            let (mut point, mut theta) = ([last.x, last.y], *turned.last().expect("the path is not empty"));
            while segment + 1 < path.len() {
                let (a, b) = (&path[segment], &path[segment + 1]);
                let length = a.distance(b);
                if travelled + length >= target && length > 0.0 {
                    let f = (target - travelled) / length;
                    point = [a.x + f * (b.x - a.x), a.y + f * (b.y - a.y)];
                    theta = turned[segment] + f * (turned[segment + 1] - turned[segment]);
                    break;
                }
                travelled += length;
                segment += 1;
            }
            let [x, y] = origin.inverse_transform_point(point);
            waypoints.push(Waypoint { x, y, theta });
        }
        Ok(Self { waypoints })
    }

    /// The waypoints as world-frame poses, given the pose they are relative to.
    pub fn to_world(&self, origin: &Pose2) -> Vec<Pose2> {
        self.waypoints.iter().map(|w| origin.compose(&Pose2::new(w.x, w.y, w.theta))).collect()
    }

    pub fn len(&self) -> usize {
        self.waypoints.len()
    }

    pub fn is_empty(&self) -> bool {
        self.waypoints.is_empty()
    }

    /// Index of the first waypoint with a non-finite value, if any.
    pub fn first_non_finite(&self) -> Option<usize> {
        self.waypoints.iter().position(|w| !(w.x.is_finite() && w.y.is_finite() && w.theta.is_finite()))
    }
}
