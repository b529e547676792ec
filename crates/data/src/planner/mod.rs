//! The A*+VO fusion planner of the paper's appendix ("Trajectory Generation for Point Goal
//! Navigation"): the traversability map from height slices, the exact distance field `D`, a
//! roadmap with the clearance-penalised A* cost, the three-state known map accumulated by ray
//! casting over the robot's receptive field, the farthest line-of-sight local goal, and the
//! truncated velocity-obstacle controller with its soft objective `J(u)`.
//!
//! Where the paper and geometry disagree the geometry wins, and it is said here: the paper
//! writes `p_rel = p^c − p^o` and calls `p_relᵀ v_rel > 0` closing; with that definition a
//! positive product means the corner moves away. The controller uses the closing condition
//! `(p^o − p^c)ᵀ v_rel > 0`, which is what the text means.
//!
//! Additions the paper does not describe, all in [`FollowingConfig`], each needed for episodes in
//! cluttered, crowded scenes to finish:
//! * at each re-plan, pedestrians standing still within view block the roadmap edges near them,
//!   so the A* guide leads around a person who stopped in the robot's way (otherwise the VO
//!   controller, which only avoids, and the person, who waits, deadlock);
//! * a new A* route replaces the one being followed only when clearly cheaper or when the old
//!   one became unusable (near-equal routes would otherwise alternate every re-plan);
//! * a robot that has neither moved nor turned for a while backs away from obstacles for a few
//!   steps (the objective has no term that gets it out of a corner);
//! * an observation from (almost) the pose of the previous one is skipped.
//!
//! The robot may also reverse slowly (`RobotConfig::max_reverse_speed`), and a goal almost
//! straight behind keeps the current turning direction (`ControllerConfig::behind_angle`).

mod astar;
mod config;
mod crowd;
mod distance;
mod episode;
mod footprint;
mod geodesic;
mod known;
mod map2;
mod roadmap;
mod vo;

pub use crate::pose::Placement;
pub use astar::{AStar, GraphPath};
pub use config::{
    ControllerConfig, Drive, EpisodeConfig, KnownMapConfig, PlannerConfig, RoadmapConfig, RobotConfig,
};
pub use crowd::{Crowd, MovingDisc, Walker, Walkers};
pub use distance::{CappedDistance, clearance, dt1d, edt};
pub use episode::{GuidePath, Knowledge, Outcome, PlannedEpisode, PlannerMap, Profile};
pub use footprint::{Cover, Footprint};
pub use geodesic::{geodesic_distance, geodesic_route};
pub use known::{Cell, KnownMap, ReceptiveField};
pub use map2::{Map2, traversability};
pub use roadmap::{
    Edge, EdgeRules, Roadmap, RoadmapState, clear_segment, link_cost, segment_min_distance,
    segment_point_distance,
};
pub use vo::{
    Command, Controller, Decision, Desired, Situation, in_truncated_vo, integrate, integrate_at,
    point_velocity,
};
