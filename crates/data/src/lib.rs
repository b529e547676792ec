//! The data core of span-nav: geometry, occupancy grids, cameras, trajectories, configs and the
//! on-disk dataset format. No burn dependency, so everything here compiles and tests fast.
//!
//! Conventions (DESIGN.md): egocentric frames are right-handed with x forward, y left, z up;
//! metres, seconds, radians (counter-clockwise positive, wrapped to (-π, π]).

pub mod camera;
pub mod config;
pub mod dataset;
pub mod draw;
pub mod durable;
pub mod generate;
pub mod grid;
pub mod import;
pub mod occupancy;
pub mod planner;
pub mod pose;
pub mod progress;
pub mod realworld;
pub mod rng;
pub mod trajectory;
pub mod world;

pub use camera::{CameraMount, CameraSpec};
pub use grid::{AxisSpec, GridSpec, Voxel};
pub use occupancy::{OccupancyGrid, Overlap};
pub use pose::{Placement, Pose2, wrap_angle};
pub use trajectory::{Trajectory, Waypoint};
