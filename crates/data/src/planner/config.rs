//! `PlannerConfig`: every constant of the A*+VO planner, with the paper's values as defaults
//! where it gives them (`z_limit = 0.7 m`, the receptive field `[-2, 4] × [-2, 2] m`, the
//! `1.5 d_pref` and `2 w_c` of `J_dyn`); the rest are this project's choices, documented here.

use serde::{Deserialize, Serialize};

use super::known::ReceptiveField;
use crate::config::{Invalid, Validate, require_counts, require_positive, require_positive_all};

/// How the robot can move.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Drive {
    /// `(v, ω)`: forward speed and yaw rate.
    Differential,
    /// `(v_x, v_y, ω)`: any planar velocity and yaw rate.
    Holonomic,
}

/// The robot: footprint and motion limits.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RobotConfig {
    /// Footprint length `L` along x, metres.
    pub length: f64,
    /// Footprint width `W` along y, metres.
    pub width: f64,
    pub drive: Drive,
    /// Forward speed limit, m/s.
    pub max_speed: f64,
    /// Backward speed limit, m/s (0: the robot never reverses).
    pub max_reverse_speed: f64,
    /// Sideways speed limit (holonomic only), m/s.
    pub max_lateral_speed: f64,
    /// Yaw-rate limit, rad/s.
    pub max_yaw_rate: f64,
    /// Translational acceleration limit, m/s².
    pub max_accel: f64,
    /// Yaw acceleration limit, rad/s².
    pub max_yaw_accel: f64,
}

impl Default for RobotConfig {
    fn default() -> Self {
        Self {
            length: 0.5,
            width: 0.35,
            drive: Drive::Differential,
            max_speed: 0.6,
            max_reverse_speed: 0.15,
            max_lateral_speed: 0.3,
            max_yaw_rate: 1.2,
            max_accel: 1.5,
            max_yaw_accel: 3.0,
        }
    }
}

/// The roadmap and its A* cost.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RoadmapConfig {
    /// Jittered-grid node spacing, metres.
    pub node_spacing: f64,
    /// Jitter as a fraction of the spacing (0 = a regular grid, 1 = up to ± half a spacing).
    pub jitter: f64,
    /// Nodes closer than this are joined by an edge, metres.
    pub connect_radius: f64,
    /// Minimum distance-field value along a usable edge, metres (the footprint's half width
    /// plus a margin: the controller handles the exact rectangle).
    pub edge_clearance: f64,
    /// `λ` of `w(e) = ‖p_i − p_j‖ + λ·max(0, d_pref − d_min(e))`.
    pub clearance_penalty: f64,
}

impl Default for RoadmapConfig {
    fn default() -> Self {
        Self {
            node_spacing: 0.4,
            jitter: 0.5,
            connect_radius: 0.75,
            edge_clearance: 0.25,
            clearance_penalty: 5.0,
        }
    }
}

/// The known map and re-planning.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct KnownMapConfig {
    /// What the robot observes, in its own frame (the paper: `[-2, 4] × [-2, 2]` m).
    pub field: ReceptiveField,
    /// Rays cast over 360° per observation.
    pub rays: usize,
    /// `K`: control steps between observations, roadmap filtering and A* re-runs.
    pub replan_every: usize,
}

impl Default for KnownMapConfig {
    fn default() -> Self {
        Self {
            field: ReceptiveField { x_min: -2.0, x_max: 4.0, y_min: -2.0, y_max: 2.0 },
            rays: 300,
            replan_every: 10,
        }
    }
}

/// The truncated-VO controller.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ControllerConfig {
    /// Control period, seconds.
    pub dt: f64,
    /// `T_VO`: horizon of the truncated velocity obstacles, seconds.
    pub t_vo: f64,
    /// `T_look`: forward rollout horizon, seconds (longer than a full stop takes).
    pub t_look: f64,
    /// Time between rollout checks, seconds.
    pub rollout_step: f64,
    /// Near obstacles the footprint's sweep is checked exactly on pieces of at most twice this
    /// many metres of motion (and the footprint grown by it).
    pub collision_step: f64,
    /// Candidate values per axis of the dynamic window.
    pub samples_v: usize,
    pub samples_lateral: usize,
    pub samples_yaw: usize,
    /// Weights of `J(u)`.
    pub w_v: f64,
    pub w_curr: f64,
    pub w_speed: f64,
    pub w_omega: f64,
    pub w_c: f64,
    pub w_a: f64,
    /// `ε_c` of the clearance penalties, metres.
    pub eps_c: f64,
    /// `r_eff`: footprint margin subtracted from clearances in `J_stat` and `J_dyn`, metres
    /// (the footprint's half width).
    pub r_eff: f64,
    /// Hard minimum gap between the footprint and a dynamic obstacle, metres; also inflates the
    /// truncated VO discs.
    pub dynamic_margin: f64,
    /// Heading error above which the robot turns in place (`v_des = 0`), radians.
    pub turn_in_place_angle: f64,
    /// A goal with a heading error beyond this (radians) is "behind": the robot keeps turning
    /// the way it already turns, so the sign of a ±π error cannot flip the turn every step.
    pub behind_angle: f64,
    /// `ω_des = gain · heading error`, 1/s.
    pub heading_gain: f64,
    /// `v_des` falls linearly to zero over this distance to the final goal, metres.
    pub slowdown_distance: f64,
    /// Local goals are searched on the A* path up to this far from the robot, metres.
    pub local_goal_range: f64,
    /// A local goal is in line of sight when the known map's distance along the segment stays
    /// at or above this, metres.
    pub line_of_sight_clearance: f64,
}

impl Default for ControllerConfig {
    fn default() -> Self {
        Self {
            dt: 0.1,
            t_vo: 2.0,
            t_look: 1.5,
            rollout_step: 0.25,
            collision_step: 0.02,
            samples_v: 5,
            samples_lateral: 3,
            samples_yaw: 7,
            w_v: 1.0,
            w_curr: 0.3,
            w_speed: 0.2,
            w_omega: 0.4,
            w_c: 0.02,
            w_a: 1.0,
            eps_c: 0.05,
            r_eff: 0.175,
            dynamic_margin: 0.2,
            turn_in_place_angle: 1.0,
            behind_angle: 2.6,
            heading_gain: 1.5,
            slowdown_distance: 1.0,
            local_goal_range: 3.0,
            line_of_sight_clearance: 0.18,
        }
    }
}

/// When an episode ends.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EpisodeConfig {
    pub max_steps: usize,
    /// Reached when the robot centre is this close to the goal, metres.
    pub goal_tolerance: f64,
    /// Stuck when the distance to the goal has not improved by `stuck_progress` metres in this
    /// many seconds.
    pub stuck_seconds: f64,
    pub stuck_progress: f64,
}

impl Default for EpisodeConfig {
    fn default() -> Self {
        Self { max_steps: 2000, goal_tolerance: 0.25, stuck_seconds: 60.0, stuck_progress: 0.25 }
    }
}

/// What this project adds to the paper's planner so that episodes in cluttered, crowded scenes
/// finish: route commitment, planning around people who stopped, and backing out of corners.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FollowingConfig {
    /// Spacing of the points of the A* path searched for local goals, metres.
    pub guide_spacing: f64,
    /// A new A* route replaces the one being followed only if it is cheaper by this much
    /// (cost, metres), or if the old one became unusable.
    pub route_hysteresis: f64,
    /// Below this speed (m/s) a pedestrian in view counts as standing and blocks the roadmap.
    pub standing_speed: f64,
    /// Observations are skipped while the robot is within this many metres (and radians) of the
    /// pose of the previous one: they would add nothing.
    pub same_view: f64,
    /// A robot that moved less than `wedged_distance` metres and turned less than `wedged_turn`
    /// radians over the last `wedged_steps` control steps is wedged: for `recovery_steps` steps
    /// it takes the safe command that gains the most clearance (the paper's objective has no
    /// term that backs a robot out of a corner).
    pub wedged_steps: usize,
    pub wedged_distance: f64,
    pub wedged_turn: f64,
    pub recovery_steps: usize,
}

impl Default for FollowingConfig {
    fn default() -> Self {
        Self {
            guide_spacing: 0.2,
            route_hysteresis: 0.5,
            standing_speed: 0.1,
            same_view: 0.05,
            wedged_steps: 30,
            wedged_distance: 0.1,
            wedged_turn: 0.3,
            recovery_steps: 10,
        }
    }
}

/// Every constant of the A*+VO planner.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PlannerConfig {
    /// Height slices below this are OR-ed into the traversability map, metres (paper: 0.7).
    pub z_limit: f64,
    /// `d_pref`: preferred clearance, in the A* edge cost and in `J_stat` / `J_dyn`, metres.
    pub preferred_clearance: f64,
    pub robot: RobotConfig,
    pub roadmap: RoadmapConfig,
    pub known_map: KnownMapConfig,
    pub controller: ControllerConfig,
    pub following: FollowingConfig,
    pub episode: EpisodeConfig,
}

impl Default for PlannerConfig {
    fn default() -> Self {
        Self {
            z_limit: 0.7,
            preferred_clearance: 0.3,
            robot: RobotConfig::default(),
            roadmap: RoadmapConfig::default(),
            known_map: KnownMapConfig::default(),
            controller: ControllerConfig::default(),
            following: FollowingConfig::default(),
            episode: EpisodeConfig::default(),
        }
    }
}

impl Validate for PlannerConfig {
    fn validate(&self) -> Result<(), Invalid> {
        require_positive("z_limit", self.z_limit)?;
        require_positive("preferred_clearance", self.preferred_clearance)?;
        let r = &self.robot;
        require_positive_all(&[
            ("length", r.length),
            ("width", r.width),
            ("max_speed", r.max_speed),
            ("max_lateral_speed", r.max_lateral_speed),
            ("max_yaw_rate", r.max_yaw_rate),
            ("max_accel", r.max_accel),
            ("max_yaw_accel", r.max_yaw_accel),
        ])
        .map_err(|e| e.within("robot"))?;
        if !(r.max_reverse_speed >= 0.0 && r.max_reverse_speed.is_finite()) {
            return Err(Invalid::new("robot.max_reverse_speed", "expected a finite number ≥ 0"));
        }
        let m = &self.roadmap;
        require_positive_all(&[
            ("node_spacing", m.node_spacing),
            ("connect_radius", m.connect_radius),
            ("edge_clearance", m.edge_clearance),
        ])
        .map_err(|e| e.within("roadmap"))?;
        if !(0.0..=1.0).contains(&m.jitter) {
            return Err(Invalid::new("roadmap.jitter", format!("expected 0..=1, got {}", m.jitter)));
        }
        if !(m.clearance_penalty >= 0.0 && m.clearance_penalty.is_finite()) {
            return Err(Invalid::new("roadmap.clearance_penalty", "expected a finite number ≥ 0"));
        }
        let k = &self.known_map;
        let f = &k.field;
        if !(f.x_min < 0.0 && f.x_max > 0.0 && f.y_min < 0.0 && f.y_max > 0.0) {
            return Err(Invalid::new(
                "known_map.field",
                "expected the field to contain the robot (min < 0 < max)",
            ));
        }
        require_counts(&[("known_map.rays", k.rays), ("known_map.replan_every", k.replan_every)])?;
        let c = &self.controller;
        require_positive_all(&[
            ("dt", c.dt),
            ("t_vo", c.t_vo),
            ("t_look", c.t_look),
            ("rollout_step", c.rollout_step),
            ("collision_step", c.collision_step),
            ("eps_c", c.eps_c),
            ("heading_gain", c.heading_gain),
            ("slowdown_distance", c.slowdown_distance),
            ("local_goal_range", c.local_goal_range),
            ("turn_in_place_angle", c.turn_in_place_angle),
            ("behind_angle", c.behind_angle),
        ])
        .map_err(|e| e.within("controller"))?;
        for (key, v) in [
            ("w_v", c.w_v),
            ("w_curr", c.w_curr),
            ("w_speed", c.w_speed),
            ("w_omega", c.w_omega),
            ("w_c", c.w_c),
            ("w_a", c.w_a),
            ("r_eff", c.r_eff),
            ("dynamic_margin", c.dynamic_margin),
            ("line_of_sight_clearance", c.line_of_sight_clearance),
        ] {
            if !(v >= 0.0 && v.is_finite()) {
                return Err(Invalid::new(
                    format!("controller.{key}"),
                    format!("expected a finite number ≥ 0, got {v}"),
                ));
            }
        }
        require_counts(&[
            ("controller.samples_v", c.samples_v),
            ("controller.samples_lateral", c.samples_lateral),
            ("controller.samples_yaw", c.samples_yaw),
        ])?;
        let f = &self.following;
        require_positive_all(&[
            ("guide_spacing", f.guide_spacing),
            ("route_hysteresis", f.route_hysteresis),
            ("standing_speed", f.standing_speed),
            ("same_view", f.same_view),
            ("wedged_distance", f.wedged_distance),
            ("wedged_turn", f.wedged_turn),
        ])
        .map_err(|e| e.within("following"))?;
        require_counts(&[
            ("following.wedged_steps", f.wedged_steps),
            ("following.recovery_steps", f.recovery_steps),
        ])?;
        let e = &self.episode;
        require_counts(&[("episode.max_steps", e.max_steps)])?;
        require_positive("episode.goal_tolerance", e.goal_tolerance)?;
        require_positive("episode.stuck_seconds", e.stuck_seconds)?;
        require_positive("episode.stuck_progress", e.stuck_progress)?;
        Ok(())
    }
}
