//! `Pose2`: a planar pose `(x, y, yaw)` and the frame algebra between world and robot frames.

use std::f64::consts::{PI, TAU};

use serde::{Deserialize, Serialize};

/// Wraps an angle in radians to (-π, π].
pub fn wrap_angle(angle: f64) -> f64 {
    let wrapped = angle - TAU * ((angle + PI) / TAU).floor();
    // `wrapped` is in [-π, π); map -π (and rounding just below it) to π.
    if wrapped <= -PI { wrapped + TAU } else { wrapped }
}

/// A planar pose: position in metres and heading in radians (counter-clockwise from +x).
///
/// Read as a rigid transform it maps points from the frame it describes into its parent frame:
/// a robot pose in the world maps egocentric points to world points. Serialised as `[x, y, yaw]`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(from = "[f64; 3]", into = "[f64; 3]")]
pub struct Pose2 {
    pub x: f64,
    pub y: f64,
    pub yaw: f64,
}

impl From<[f64; 3]> for Pose2 {
    fn from([x, y, yaw]: [f64; 3]) -> Self {
        Self { x, y, yaw }
    }
}

impl From<Pose2> for [f64; 3] {
    fn from(p: Pose2) -> Self {
        [p.x, p.y, p.yaw]
    }
}

impl Pose2 {
    /// A pose with `yaw` wrapped to (-π, π].
    pub fn new(x: f64, y: f64, yaw: f64) -> Self {
        Self { x, y, yaw: wrap_angle(yaw) }
    }

    pub fn is_finite(&self) -> bool {
        self.x.is_finite() && self.y.is_finite() && self.yaw.is_finite()
    }

    /// `self ∘ other`: `other` is expressed in the frame of `self`; the result is in the parent
    /// frame of `self`.
    pub fn compose(&self, other: &Pose2) -> Pose2 {
        let [x, y] = self.transform_point([other.x, other.y]);
        Pose2::new(x, y, self.yaw + other.yaw)
    }

    /// The inverse transform: `p.compose(&p.inverse())` is the identity.
    pub fn inverse(&self) -> Pose2 {
        let (s, c) = self.yaw.sin_cos();
        Pose2::new(-(c * self.x + s * self.y), s * self.x - c * self.y, -self.yaw)
    }

    /// `self` expressed in the frame of `base` (`base⁻¹ ∘ self`): a world pose made egocentric.
    pub fn relative_to(&self, base: &Pose2) -> Pose2 {
        base.inverse().compose(self)
    }

    /// Maps a point from this pose's frame to the parent frame (egocentric → world).
    pub fn transform_point(&self, p: [f64; 2]) -> [f64; 2] {
        Placement::new(self).to_world(p)
    }

    /// Maps a point from the parent frame into this pose's frame (world → egocentric).
    pub fn inverse_transform_point(&self, p: [f64; 2]) -> [f64; 2] {
        Placement::new(self).to_body(p)
    }

    /// Euclidean distance between the positions of two poses.
    pub fn distance(&self, other: &Pose2) -> f64 {
        (self.x - other.x).hypot(self.y - other.y)
    }
}

/// A pose with its rotation's sine and cosine computed once, for repeated frame changes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Placement {
    pub x: f64,
    pub y: f64,
    pub sin: f64,
    pub cos: f64,
}

impl Placement {
    pub fn new(pose: &Pose2) -> Self {
        let (sin, cos) = pose.yaw.sin_cos();
        Self { x: pose.x, y: pose.y, sin, cos }
    }

    /// Robot-frame point to world.
    pub fn to_world(&self, [bx, by]: [f64; 2]) -> [f64; 2] {
        [self.x + self.cos * bx - self.sin * by, self.y + self.sin * bx + self.cos * by]
    }

    /// World point to robot frame.
    pub fn to_body(&self, [px, py]: [f64; 2]) -> [f64; 2] {
        let (dx, dy) = (px - self.x, py - self.y);
        [self.cos * dx + self.sin * dy, -self.sin * dx + self.cos * dy]
    }
}
