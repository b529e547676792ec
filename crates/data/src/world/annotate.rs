//! Annotation as the paper's simulator pipeline does it: the egocentric occupancy crop around
//! the robot (static world plus pedestrians at that time), and the traversability map the
//! planner plans on.

use super::voxels::VoxelWorld;
use crate::grid::{GridSpec, Voxel};
use crate::occupancy::OccupancyGrid;
use crate::planner::{Map2, traversability};
use crate::pose::Pose2;

/// A pedestrian as the world sees it at one time: a vertical cylinder standing on the ground.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Person {
    pub position: [f64; 2],
    pub radius: f64,
    pub height: f64,
}

/// The occupancy of `grid` (robot frame) with the robot at `pose`: a voxel is occupied when the
/// world voxel holding its centre is, or when its centre is inside a person.
pub fn crop_occupancy(
    world: &VoxelWorld,
    pose: &Pose2,
    grid: &GridSpec,
    persons: &[Person],
) -> OccupancyGrid {
    let mut out = OccupancyGrid::new(*grid);
    let [nz, nx, ny] = grid.shape_zxy();
    let (s, c) = pose.yaw.sin_cos();
    for x in 0..nx {
        for y in 0..ny {
            let [cx, cy, _] = grid.center_of(Voxel { x, y, z: 0 });
            let (wx, wy) = (pose.x + c * cx - s * cy, pose.y + s * cx + c * cy);
            let (ix, iy) = (world.x.cell_of(wx), world.y.cell_of(wy));
            let person_top = persons
                .iter()
                .filter(|p| (p.position[0] - wx).hypot(p.position[1] - wy) <= p.radius)
                .map(|p| p.height)
                .fold(f64::NEG_INFINITY, f64::max);
            for z in 0..nz {
                let cz = grid.z.center_of(z);
                let in_world = match (ix, iy, world.z.cell_of(cz)) {
                    (Some(ix), Some(iy), Some(iz)) => {
                        world.material(ix as isize, iy as isize, iz as isize) != 0
                    }
                    _ => false,
                };
                if in_world || cz < person_top {
                    out.set(Voxel { x, y, z }, true);
                }
            }
        }
    }
    out
}

/// The world's traversability map for the planner: the paper's OR of the height slices below
/// `z_limit`, one cell per world column (`true` = not traversable).
pub fn traversability_map(world: &VoxelWorld, z_limit: f64) -> Map2<bool> {
    let (nx, ny, nz) = world.dims();
    let slices: Vec<Map2<bool>> = (0..nz)
        .map(|iz| {
            let mut slice = Map2::filled([world.x.min, world.y.min], world.x.resolution, nx, ny, false);
            for iy in 0..ny {
                for ix in 0..nx {
                    slice.set(ix, iy, world.material(ix as isize, iy as isize, iz as isize) != 0);
                }
            }
            slice
        })
        .collect();
    traversability(&slices, world.z.resolution, z_limit)
}

/// The map the planner plans on: [`traversability_map`] plus the road surface (asphalt, not
/// zebra crossings), which a sidewalk robot does not walk along.
pub fn planning_map(world: &VoxelWorld, z_limit: f64) -> Map2<bool> {
    let mut map = traversability_map(world, z_limit);
    let road = super::material::material("asphalt");
    for iy in 0..map.height {
        for ix in 0..map.width {
            if world.ground(ix, iy) == road {
                map.set(ix, iy, true);
            }
        }
    }
    map
}
