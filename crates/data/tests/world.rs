//! Procedural worlds, the renderer and the occupancy crop: analytic scenes and brute force.

use data::grid::Voxel;
use data::rng::Rng;
use data::world::{
    IndoorConfig, Person, VoxelWorld, crop_occupancy, generate_indoor, render, traversability_map,
};
use data::{AxisSpec, CameraMount, CameraSpec, GridSpec, Pose2};

/// An empty 10 × 10 × 6 m world with one wall: x ∈ [4, 4.2) m, full width and height.
fn wall_world() -> VoxelWorld {
    let mut world = VoxelWorld::new(
        AxisSpec::new(-5.0, 5.0, 0.05),
        AxisSpec::new(-5.0, 5.0, 0.05),
        AxisSpec::new(0.0, 6.0, 0.1),
        5,
    );
    world.fill_box([4.0, -5.0, 0.0, 4.2, 5.0, 6.0], 1, 0);
    world
}

fn camera(width: u32, height: u32) -> CameraSpec {
    CameraSpec::from_hfov(
        "front",
        width,
        height,
        80f64.to_radians(),
        CameraMount { z: 1.0, ..Default::default() },
    )
}

#[test]
fn a_wall_at_a_known_distance_gives_that_depth_in_every_pixel() {
    let world = wall_world();
    let cam = camera(64, 48);
    let frame = render(&world, &cam, &Pose2::new(0.0, 0.0, 0.0), &[]);
    // The wall face is at x = 4 m: depth along the optical axis is 4 m wherever the wall is
    // seen; the lower rows see the ground first.
    let mut wall_pixels = 0;
    for (i, &d) in frame.depth.iter().enumerate() {
        let (u, v) = ((i % 64) as f64 + 0.5, (i / 64) as f64 + 0.5);
        let ray = cam.ray(u, v);
        let ground_t = if ray[2] < 0.0 { -1.0 / ray[2] } else { f64::INFINITY };
        let want = 4.0f64.min(ground_t);
        assert!((f64::from(d) - want).abs() < 1e-4, "pixel ({u}, {v}): {d} vs {want}");
        wall_pixels += usize::from(want == 4.0);
    }
    assert!(wall_pixels > 64 * 20);
    // Rotated by a known yaw the wall is farther along the optical axis at the centre pixel.
    let turned = render(&world, &cam, &Pose2::new(0.0, 0.0, 0.3), &[]);
    let centre = turned.depth[24 * 64 + 32];
    let ray = cam.ray(32.5, 24.5);
    let (s, c) = 0.3f64.sin_cos();
    let along_x = c * ray[0] - s * ray[1];
    assert!((f64::from(centre) - 4.0 / along_x).abs() < 1e-4);
}

#[test]
fn a_box_appears_at_its_projected_pixel_position() {
    let mut world = VoxelWorld::new(
        AxisSpec::new(-5.0, 5.0, 0.05),
        AxisSpec::new(-5.0, 5.0, 0.05),
        AxisSpec::new(0.0, 3.0, 0.1),
        5,
    );
    // A 0.2 m box centred at (3, 0.5, 1.0).
    world.fill_box([2.9, 0.4, 0.9, 3.1, 0.6, 1.1], 10, 0);
    let cam = camera(160, 120);
    let robot = Pose2::new(0.0, 0.0, 0.0);
    let frame = render(&world, &cam, &robot, &[]);
    let [u, v, depth] = cam.project([2.9, 0.5, 1.0]).unwrap(); // its front face centre
    let (pu, pv) = (u.floor() as usize, v.floor() as usize);
    assert!((f64::from(frame.depth[pv * 160 + pu]) - depth).abs() < 1e-3, "the box is at its projection");
    // Blue fabric, not the floor or the fog around it.
    let px = frame.rgb.get_pixel(pu as u32, pv as u32).0;
    assert!(px[2] > px[0] && px[2] > px[1], "{px:?}");
    // Its projected extent: pixels just outside the box's silhouette see past it.
    let [u_left, ..] = cam.project([2.9, 0.62, 1.0]).unwrap();
    assert!(frame.depth[pv * 160 + u_left.floor() as usize].is_infinite());
}

#[test]
fn people_are_rendered_and_occupy_the_crop() {
    let world = wall_world();
    let cam = camera(64, 48);
    let person = Person { position: [2.0, 0.0], radius: 0.25, height: 1.7 };
    let frame = render(&world, &cam, &Pose2::new(0.0, 0.0, 0.0), &[person]);
    let centre = frame.depth[24 * 64 + 32];
    // The centre pixel's ray passes 0.7 mm beside the person's axis: the surface is a hair
    // farther than 1.75 m.
    assert!((f64::from(centre) - 1.75).abs() < 2e-3, "the person's front at 1.75 m: {centre}");
    let child = Person { height: 1.2, ..person };
    let crop = crop_occupancy(&world, &Pose2::new(0.0, 0.0, 0.0), &GridSpec::default(), &[child]);
    let grid = GridSpec::default();
    let at = |x: f64, y: f64, z: f64| crop.get(grid.voxel_of(x, y, z).unwrap());
    assert!(at(2.0, 0.0, 1.0) && at(2.2, 0.0, 0.05) && !at(2.0, 0.0, 1.35) && !at(2.3, 0.0, 1.0));
    let ahead = crop_occupancy(&world, &Pose2::new(0.5, 0.0, 0.0), &GridSpec::default(), &[]);
    let wall = |x: f64| ahead.get(grid.voxel_of(x, 1.0, 0.5).unwrap());
    assert!(!wall(3.47) && wall(3.52), "the wall starts 3.5 m ahead of a robot at x = 0.5 m");
}

/// Brute force: every world voxel is mapped into the egocentric grid, and a grid voxel is
/// occupied when the world voxel that holds its centre is (walking the world instead of the grid).
#[test]
fn the_crop_equals_a_brute_force_crop_at_random_poses() {
    let config = IndoorConfig { width: 6.0, depth: 5.0, ..IndoorConfig::default() };
    let world = generate_indoor(&config, 11);
    let grid = GridSpec::default();
    let mut rng = Rng::new(3);
    let (nx, ny, nz) = world.dims();
    for _ in 0..4 {
        let pose = Pose2::new(
            rng.range(0.0, 6.0),
            rng.range(0.0, 5.0),
            rng.range(-std::f64::consts::PI, std::f64::consts::PI),
        );
        let crop = crop_occupancy(&world, &pose, &grid, &[]);
        let mut expected = data::OccupancyGrid::new(grid);
        let [gz, gx, gy] = grid.shape_zxy();
        for x in 0..gx {
            for y in 0..gy {
                let [cx, cy, _] = grid.center_of(Voxel { x, y, z: 0 });
                let [wx, wy] = pose.transform_point([cx, cy]);
                let (ix, iy) = ((wx / 0.05).floor(), (wy / 0.05).floor());
                if ix < 0.0 || iy < 0.0 || ix as usize >= nx || iy as usize >= ny {
                    continue;
                }
                for z in 0..gz.min(nz) {
                    if world.material(ix as isize, iy as isize, z as isize) != 0 {
                        expected.set(Voxel { x, y, z }, true);
                    }
                }
            }
        }
        assert_eq!(crop, expected);
        assert!(crop.count() > 0);
    }
}

#[test]
fn indoor_scenes_are_deterministic_navigable_and_furnished() {
    let config = IndoorConfig::default();
    let a = generate_indoor(&config, 5);
    let b = generate_indoor(&config, 5);
    let c = generate_indoor(&config, 6);
    assert_eq!(a, b, "the same seed gives the same world");
    assert_ne!(a.materials(), c.materials(), "another seed gives another world");
    assert!(a.rooms.len() >= 2 && a.rooms.len() <= 8);
    assert!(
        a.objects
            .iter()
            .any(|o| ["table", "desk", "sofa", "bed", "counter", "cabinet", "bench"]
                .contains(&o.name.as_str()))
    );
    // Tables and desks leave room under the top: at 0.3 m only the legs are occupied.
    for table in a.objects.iter().filter(|o| o.name == "table" || o.name == "desk") {
        let [x0, y0, _, x1, y1, _] = table.bounds;
        let centre = [(x0 + x1) / 2.0, (y0 + y1) / 2.0];
        assert!(!a.occupied_at(centre[0], centre[1], 0.35) && a.occupied_at(centre[0], centre[1], 0.75));
    }
    // The traversability map is the OR of the slices below 0.7 m: table tops at 0.7-0.8 m are not in it.
    let trav = traversability_map(&a, 0.7);
    let free = trav.cells.iter().filter(|&&o| !o).count() as f64 / trav.cells.len() as f64;
    assert!(free > 0.5, "most of the floor is free: {free}");
    // Every room is reachable from every other through the doors (flood fill on the free
    // cells that have room for a 0.35 m wide robot).
    let field = data::planner::clearance(&trav);
    let passable: Vec<bool> = field.cells.iter().map(|&d| d > 0.2).collect();
    let centre_cell = |r: &data::world::Room| {
        let p = [(r.bounds[0] + r.bounds[2]) / 2.0, (r.bounds[1] + r.bounds[3]) / 2.0];
        // The nearest passable cell to the room centre.
        let mut best = (f64::INFINITY, 0);
        for (i, &ok) in passable.iter().enumerate() {
            let q = trav.center(i % trav.width, i / trav.width);
            let d = (q[0] - p[0]).hypot(q[1] - p[1]);
            let inside = q[0] > r.bounds[0] && q[0] < r.bounds[2] && q[1] > r.bounds[1] && q[1] < r.bounds[3];
            if ok && inside && d < best.0 {
                best = (d, i);
            }
        }
        best.1
    };
    let mut seen = vec![false; passable.len()];
    let start = centre_cell(&a.rooms[0]);
    let mut stack = vec![start];
    seen[start] = true;
    while let Some(i) = stack.pop() {
        let (x, y) = ((i % trav.width) as isize, (i / trav.width) as isize);
        for (dx, dy) in [(1, 0), (-1, 0), (0, 1), (0, -1)] {
            let (nx, ny) = (x + dx, y + dy);
            if nx >= 0 && ny >= 0 && (nx as usize) < trav.width && (ny as usize) < trav.height {
                let j = ny as usize * trav.width + nx as usize;
                if passable[j] && !seen[j] {
                    seen[j] = true;
                    stack.push(j);
                }
            }
        }
    }
    for room in &a.rooms {
        assert!(seen[centre_cell(room)], "room {} is reachable", room.kind);
    }
}
