//! Procedural worlds: a voxel world with a material and an object label per voxel, the scenes
//! built in it, what a camera sees of it, and the egocentric occupancy crop.
//!
//! World frame: right-handed, z up, metres; voxels are 0.05 × 0.05 × 0.1 m (DESIGN.md's grid
//! resolution), the ground is the plane z = 0 under the lowest slice.

mod annotate;
mod indoor;
mod material;
mod render;
mod urban;
mod voxels;

pub use annotate::{Person, crop_occupancy, planning_map, traversability_map};
pub use indoor::{IndoorConfig, RoomKind, generate_indoor};
pub use material::{MATERIALS, Material, MaterialId, material};
pub use render::{Frame, render};
pub use urban::{UrbanConfig, generate_urban};
pub use voxels::{ObjectInfo, Room, VoxelWorld};
