//! Grids, occupancy, poses, trajectories and cameras: properties against brute force.

use std::f64::consts::PI;

use data::config::Validate;
use data::{
    AxisSpec, CameraMount, CameraSpec, GridSpec, OccupancyGrid, Pose2, Trajectory, Voxel, wrap_angle,
};
use proptest::prelude::*;

fn small_grid() -> GridSpec {
    GridSpec {
        x: AxisSpec::new(-0.4, 0.8, 0.1),
        y: AxisSpec::new(-0.3, 0.3, 0.1),
        z: AxisSpec::new(0.0, 0.5, 0.1),
    }
}

/// 3 × 3 × 3 = 27 voxels: the last packed byte has padding bits.
fn odd_grid() -> GridSpec {
    GridSpec {
        x: AxisSpec::new(0.0, 0.3, 0.1),
        y: AxisSpec::new(0.0, 0.3, 0.1),
        z: AxisSpec::new(0.0, 0.3, 0.1),
    }
}

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() < 1e-9
}

fn angle_close(a: f64, b: f64) -> bool {
    wrap_angle(a - b).abs() < 1e-9
}

#[test]
fn default_grid_is_design_md_grid() {
    let spec = GridSpec::default();
    spec.validate().unwrap();
    assert_eq!(spec.shape_zxy(), [16, 120, 80]);
    assert_eq!(spec.packed_bytes(), 19_200);
    assert_eq!(spec.voxel_of(0.0, 0.0, 0.0), Some(Voxel { x: 40, y: 40, z: 0 }));
    assert_eq!(spec.voxel_of(-2.0, -2.0, 0.0), Some(Voxel { x: 0, y: 0, z: 0 }));
    assert_eq!(spec.voxel_of(4.0, 0.0, 0.0), None, "max is exclusive");
    assert_eq!(spec.voxel_of(3.999, 1.999, 1.599), Some(Voxel { x: 119, y: 79, z: 15 }));
}

#[test]
fn bad_grid_specs_name_the_key() {
    let mut spec = GridSpec::default();
    spec.x.resolution = 0.07; // 6 m / 0.07 m is not whole
    assert_eq!(spec.validate().unwrap_err().key, "x.resolution");
    let mut spec = GridSpec::default();
    spec.z.resolution = -0.1;
    assert_eq!(spec.validate().unwrap_err().key, "z.resolution");
    let mut spec = GridSpec::default();
    spec.y.max = spec.y.min;
    assert_eq!(spec.validate().unwrap_err().key, "y.max");
    let mut spec = GridSpec::default();
    spec.x.min = f64::NAN;
    assert_eq!(spec.validate().unwrap_err().key, "x.min");
}

proptest! {
    #[test]
    fn linear_index_round_trips(x in 0usize..12, y in 0usize..6, z in 0usize..5) {
        let spec = small_grid();
        let v = Voxel { x, y, z };
        let i = spec.linear_index(v);
        prop_assert!(i < spec.voxel_count());
        prop_assert_eq!(spec.voxel_at(i), v);
        // [Z, X, Y] row-major, by hand.
        prop_assert_eq!(i, (z * 12 + x) * 6 + y);
    }

    #[test]
    fn voxel_of_centre_is_the_voxel(x in 0usize..120, y in 0usize..80, z in 0usize..16) {
        let spec = GridSpec::default();
        let v = Voxel { x, y, z };
        let [cx, cy, cz] = spec.center_of(v);
        prop_assert_eq!(spec.voxel_of(cx, cy, cz), Some(v));
    }

    #[test]
    fn voxel_of_contains_the_point(px in -3.0f64..5.0, py in -3.0f64..3.0, pz in -0.5f64..2.0) {
        let spec = GridSpec::default();
        let inside = (-2.0..4.0).contains(&px) && (-2.0..2.0).contains(&py) && (0.0..1.6).contains(&pz);
        match spec.voxel_of(px, py, pz) {
            None => prop_assert!(!inside),
            Some(v) => {
                prop_assert!(inside);
                let [cx, cy, cz] = spec.center_of(v);
                prop_assert!((px - cx).abs() <= 0.025 + 1e-9);
                prop_assert!((py - cy).abs() <= 0.025 + 1e-9);
                prop_assert!((pz - cz).abs() <= 0.05 + 1e-9);
            }
        }
    }

    #[test]
    fn dense_round_trip_count_and_iou(a in proptest::collection::vec(any::<bool>(), 27),
                                      b in proptest::collection::vec(any::<bool>(), 27)) {
        let spec = odd_grid();
        let dense_a: Vec<f32> = a.iter().map(|&o| f32::from(u8::from(o))).collect();
        let dense_b: Vec<f32> = b.iter().map(|&o| f32::from(u8::from(o))).collect();
        let ga = OccupancyGrid::from_dense(spec, &dense_a).unwrap();
        let gb = OccupancyGrid::from_dense(spec, &dense_b).unwrap();
        prop_assert_eq!(ga.to_dense(), dense_a);
        prop_assert_eq!(ga.count(), a.iter().filter(|&&o| o).count() as u64);
        for (i, &occupied) in a.iter().enumerate() {
            prop_assert_eq!(ga.get(spec.voxel_at(i)), occupied);
        }
        let inter = a.iter().zip(&b).filter(|(x, y)| **x && **y).count() as u64;
        let union = a.iter().zip(&b).filter(|(x, y)| **x || **y).count() as u64;
        let overlap = ga.overlap(&gb).unwrap();
        prop_assert_eq!((overlap.intersection, overlap.union), (inter, union));
        let expected = if union == 0 { 1.0 } else { inter as f64 / union as f64 };
        prop_assert!(close(ga.iou(&gb).unwrap(), expected));
        // Packed bytes survive a round trip, padding bits stay clear.
        let again = OccupancyGrid::from_packed(spec, ga.packed().to_vec()).unwrap();
        prop_assert_eq!(again, ga);
    }

    #[test]
    fn set_then_get(ops in proptest::collection::vec((0usize..12, 0usize..6, 0usize..5, any::<bool>()), 1..60)) {
        let spec = small_grid();
        let mut grid = OccupancyGrid::new(spec);
        let mut brute = vec![false; spec.voxel_count()];
        for (x, y, z, occupied) in ops {
            let v = Voxel { x, y, z };
            grid.set(v, occupied);
            brute[spec.linear_index(v)] = occupied;
        }
        for (i, &o) in brute.iter().enumerate() {
            prop_assert_eq!(grid.get(spec.voxel_at(i)), o);
        }
        prop_assert_eq!(grid.count(), brute.iter().filter(|&&o| o).count() as u64);
    }

    #[test]
    fn footprint_marks_the_cells_over_any_occupied_voxel(
        voxels in proptest::collection::vec((0usize..12, 0usize..6, 0usize..5), 0..20),
        pool in 1usize..6,
    ) {
        let spec = small_grid(); // 12 (x) × 6 (y) × 5 (z)
        let mut grid = OccupancyGrid::new(spec);
        for &(x, y, z) in &voxels {
            grid.set(Voxel { x, y, z }, true);
        }
        let (fx, fy) = (12usize.div_ceil(pool), 6usize.div_ceil(pool));
        let footprint = grid.footprint(pool);
        prop_assert_eq!(footprint.len(), fx * fy);
        for (cell, &marked) in footprint.iter().enumerate() {
            let (cx, cy) = (cell / fy, cell % fy);
            let expected = voxels.iter().any(|&(x, y, _)| x / pool == cx && y / pool == cy);
            prop_assert_eq!(marked, expected, "cell ({}, {})", cx, cy);
        }
    }
}

#[test]
fn occupancy_rejects_bad_buffers() {
    let spec = odd_grid();
    assert!(OccupancyGrid::from_dense(spec, &[0.0; 26]).is_err());
    let mut dense = [0.0f32; 27];
    dense[5] = f32::NAN;
    assert!(OccupancyGrid::from_dense(spec, &dense).unwrap_err().to_string().contains("index 5"));
    assert!(OccupancyGrid::from_packed(spec, vec![0; 3]).is_err());
    // 27 bits use 3 bits of the 4th byte; bit 3 upward is padding.
    assert!(OccupancyGrid::from_packed(spec, vec![0, 0, 0, 0b0000_1000]).is_err());
    assert!(OccupancyGrid::from_packed(spec, vec![0, 0, 0, 0b0000_0111]).is_ok());
    let other = OccupancyGrid::new(small_grid());
    assert!(OccupancyGrid::new(spec).overlap(&other).is_err());
}

#[test]
fn top_down_png_puts_forward_up_and_left_left() {
    let spec = small_grid(); // 12 (x) × 6 (y) × 5 (z)
    let mut grid = OccupancyGrid::new(spec);
    grid.set(Voxel { x: 11, y: 5, z: 4 }, true); // far forward, far left, highest slice
    grid.set(Voxel { x: 0, y: 0, z: 0 }, true); // behind, right, floor
    let image = grid.top_down_image(2);
    assert_eq!(image.dimensions(), (12, 24));
    let high = image.get_pixel(0, 0).0; // top-left: forward-left
    let low = image.get_pixel(11, 23).0; // bottom-right: behind-right
    assert_eq!(high, [250, 220, 40], "highest slice is yellow");
    assert_eq!(low, [40, 40, 150], "floor slice is dark blue");
    assert_eq!(image.get_pixel(5, 10).0, [255, 255, 255], "free columns are white");
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("top.png");
    grid.save_top_down_png(&path, 2).unwrap();
    assert_eq!(image::open(&path).unwrap().into_rgb8(), image);
}

fn pose() -> impl Strategy<Value = Pose2> {
    (-50.0f64..50.0, -50.0f64..50.0, -PI..PI).prop_map(|(x, y, yaw)| Pose2::new(x, y, yaw))
}

fn poses_close(a: &Pose2, b: &Pose2) -> bool {
    (a.x - b.x).abs() < 1e-7 && (a.y - b.y).abs() < 1e-7 && angle_close(a.yaw, b.yaw)
}

proptest! {
    #[test]
    fn wrap_angle_range_and_equivalence(a in -100.0f64..100.0) {
        let w = wrap_angle(a);
        prop_assert!(w > -PI && w <= PI);
        prop_assert!(((a - w) / (2.0 * PI) - ((a - w) / (2.0 * PI)).round()).abs() < 1e-9);
    }

    #[test]
    fn compose_with_inverse_is_identity(p in pose()) {
        prop_assert!(poses_close(&p.compose(&p.inverse()), &Pose2::default()));
        prop_assert!(poses_close(&p.inverse().compose(&p), &Pose2::default()));
        prop_assert!(poses_close(&p.inverse().inverse(), &p));
    }

    #[test]
    fn compose_is_associative(a in pose(), b in pose(), c in pose()) {
        let left = a.compose(&b).compose(&c);
        let right = a.compose(&b.compose(&c));
        prop_assert!((left.x - right.x).abs() < 1e-6 && (left.y - right.y).abs() < 1e-6);
        prop_assert!(angle_close(left.yaw, right.yaw));
    }

    #[test]
    fn egocentric_round_trip(p in pose(), px in -10.0f64..10.0, py in -10.0f64..10.0) {
        let world = p.transform_point([px, py]);
        let back = p.inverse_transform_point(world);
        prop_assert!((back[0] - px).abs() < 1e-9 && (back[1] - py).abs() < 1e-9);
        // Same as composing with a point pose.
        let composed = p.compose(&Pose2::new(px, py, 0.0));
        prop_assert!((composed.x - world[0]).abs() < 1e-9 && (composed.y - world[1]).abs() < 1e-9);
        // relative_to undoes compose.
        let q = Pose2::new(px, py, 0.3);
        prop_assert!(poses_close(&p.compose(&q).relative_to(&p), &q));
    }
}

#[test]
fn egocentric_frame_is_x_forward_y_left() {
    let robot = Pose2::new(1.0, 2.0, PI / 2.0); // facing world +y
    let ahead = robot.transform_point([1.0, 0.0]);
    assert!(close(ahead[0], 1.0) && close(ahead[1], 3.0));
    let left = robot.transform_point([0.0, 1.0]);
    assert!(close(left[0], 0.0) && close(left[1], 2.0));
}

/// A random polyline with headings along its segments.
fn path() -> impl Strategy<Value = Vec<Pose2>> {
    (pose(), proptest::collection::vec((0.0f64..0.8, -1.0f64..1.0), 1..20)).prop_map(|(start, steps)| {
        let mut path = vec![start];
        for (length, turn) in steps {
            let last = *path.last().unwrap();
            let yaw = last.yaw + turn;
            path.push(Pose2::new(last.x + length * yaw.cos(), last.y + length * yaw.sin(), yaw));
        }
        path
    })
}

/// Distance from `p` to the polyline `path`.
fn distance_to_path(path: &[Pose2], p: &Pose2) -> f64 {
    if path.len() == 1 {
        return path[0].distance(p);
    }
    path.windows(2)
        .map(|w| {
            let (a, b) = (&w[0], &w[1]);
            let (dx, dy) = (b.x - a.x, b.y - a.y);
            let len2 = dx * dx + dy * dy;
            let t = if len2 == 0.0 {
                0.0
            } else {
                (((p.x - a.x) * dx + (p.y - a.y) * dy) / len2).clamp(0.0, 1.0)
            };
            (a.x + t * dx - p.x).hypot(a.y + t * dy - p.y)
        })
        .fold(f64::INFINITY, f64::min)
}

proptest! {
    #[test]
    fn resampled_waypoints_lie_on_the_path_at_the_spacing(
        path in path(), origin in pose(), spacing in 0.05f64..0.5, count in 1usize..12,
    ) {
        let trajectory = Trajectory::from_world_path(&origin, &path, spacing, count).unwrap();
        prop_assert_eq!(trajectory.len(), count);
        let world = trajectory.to_world(&origin);
        let total: f64 = path.windows(2).map(|w| w[0].distance(&w[1])).sum();
        let mut previous = path[0];
        for (m, p) in world.iter().enumerate() {
            prop_assert!(distance_to_path(&path, p) < 1e-6, "waypoint {m} off the path");
            // Chord length never exceeds the arc length between samples.
            prop_assert!(previous.distance(p) <= spacing + 1e-6);
            previous = *p;
            if (m + 1) as f64 * spacing > total + 1e-9 {
                prop_assert!(poses_close(p, path.last().unwrap()), "padded with the last pose");
            }
        }
    }

    #[test]
    fn trajectory_world_round_trip(path in path(), origin in pose()) {
        let trajectory = Trajectory::from_world_path(&origin, &path, 0.25, 8).unwrap();
        let world = trajectory.to_world(&origin);
        let again = Trajectory::from_world_path(&origin, &world, 1e-3, 1).unwrap();
        // The first resampled point of the mapped-back trajectory starts at waypoint 1.
        prop_assert!((again.waypoints[0].x - trajectory.waypoints[0].x).abs() < 1e-2);
        for (w, p) in trajectory.waypoints.iter().zip(&world) {
            let back = p.relative_to(&origin);
            prop_assert!((back.x - w.x).abs() < 1e-9 && (back.y - w.y).abs() < 1e-9);
            prop_assert!(angle_close(back.yaw, w.theta));
        }
    }
}

#[test]
fn straight_path_resamples_exactly() {
    let path = [Pose2::new(0.0, 0.0, 0.0), Pose2::new(1.0, 0.0, 0.0), Pose2::new(1.0, 1.0, PI / 2.0)];
    let origin = Pose2::new(0.0, 0.0, 0.0);
    let t = Trajectory::from_world_path(&origin, &path, 0.5, 5).unwrap();
    let xy: Vec<[f64; 2]> = t.waypoints.iter().map(|w| [w.x, w.y]).collect();
    let expected = [[0.5, 0.0], [1.0, 0.0], [1.0, 0.5], [1.0, 1.0], [1.0, 1.0]];
    for (got, want) in xy.iter().zip(expected) {
        assert!(close(got[0], want[0]) && close(got[1], want[1]), "{got:?} vs {want:?}");
    }
    assert!(close(t.waypoints[2].theta, PI / 4.0), "heading interpolated half way round the corner");
    assert!(close(t.waypoints[4].theta, PI / 2.0));
    // Relative to a rotated origin the same path turns into the robot frame.
    let rotated = Trajectory::from_world_path(&Pose2::new(0.0, 0.0, PI / 2.0), &path, 0.5, 1).unwrap();
    assert!(close(rotated.waypoints[0].x, 0.0) && close(rotated.waypoints[0].y, -0.5));
}

#[test]
fn the_heading_change_accumulates_past_half_a_turn() {
    // Three quarters of the unit circle about (0, 1), counter-clockwise, heading along it: at arc
    // length s the robot has turned s radians, past π from s = 3.14 on (no jump to −π).
    let path: Vec<Pose2> = (0..=400)
        .map(|i| {
            let phi = 1.5 * PI * i as f64 / 400.0;
            Pose2::new(phi.sin(), 1.0 - phi.cos(), wrap_angle(phi))
        })
        .collect();
    let t = Trajectory::from_world_path(&Pose2::default(), &path, 0.5, 8).unwrap();
    for (m, w) in t.waypoints.iter().enumerate() {
        let s = 0.5 * (m + 1) as f64;
        assert!((w.theta - s).abs() < 1e-3, "waypoint {m}: θ {} after turning {s}", w.theta);
    }
    // A path that turns right from the start goes negative, however far it turns.
    let mirrored: Vec<Pose2> = path.iter().map(|p| Pose2::new(p.x, -p.y, -p.yaw)).collect();
    let t = Trajectory::from_world_path(&Pose2::default(), &mirrored, 0.5, 8).unwrap();
    assert!((t.waypoints[7].theta + 4.0).abs() < 1e-3, "{:?}", t.waypoints[7]);
}

#[test]
fn trajectory_rejects_bad_input() {
    let origin = Pose2::default();
    assert!(Trajectory::from_world_path(&origin, &[], 0.25, 8).is_err());
    assert!(Trajectory::from_world_path(&origin, &[origin], 0.0, 8).is_err());
    assert!(Trajectory::from_world_path(&origin, &[origin], 0.25, 0).is_err());
    let nan = Pose2 { x: f64::NAN, y: 0.0, yaw: 0.0 };
    let err = Trajectory::from_world_path(&origin, &[origin, nan], 0.25, 8).unwrap_err();
    assert!(err.to_string().contains("pose 1"), "{err}");
}

fn camera() -> impl Strategy<Value = CameraSpec> {
    (16u32..256, 16u32..256, 0.5f64..2.5, -0.5f64..0.5, -0.4f64..0.4, -0.3f64..0.3, 0.1f64..1.5).prop_map(
        |(w, h, hfov, yaw, pitch, roll, z)| {
            CameraSpec::from_hfov("cam", w, h, hfov, CameraMount { x: 0.1, y: -0.05, z, yaw, pitch, roll })
        },
    )
}

proptest! {
    #[test]
    fn project_inverts_ray(camera in camera(), u in 0.0f64..1.0, v in 0.0f64..1.0, depth in 0.2f64..20.0) {
        let (u, v) = (u * f64::from(camera.width), v * f64::from(camera.height));
        let ray = camera.ray(u, v);
        let o = camera.origin();
        let point = [o[0] + depth * ray[0], o[1] + depth * ray[1], o[2] + depth * ray[2]];
        let [pu, pv, pd] = camera.project(point).unwrap();
        prop_assert!((pu - u).abs() < 1e-6 && (pv - v).abs() < 1e-6 && (pd - depth).abs() < 1e-6);
        prop_assert!(camera.in_image(pu, pv));
    }
}

#[test]
fn forward_camera_sees_left_on_the_left_and_up_at_the_top() {
    let camera = CameraSpec::default();
    camera.validate().unwrap();
    let [u, v, d] = camera.project([2.0, 0.0, 0.5]).unwrap();
    assert!(close(u, 64.0) && close(v, 64.0) && close(d, 2.0), "optical axis hits the principal point");
    let [u_left, ..] = camera.project([2.0, 0.5, 0.5]).unwrap();
    assert!(u_left < 64.0, "points to the left (+y) appear left");
    let [_, v_up, _] = camera.project([2.0, 0.0, 1.0]).unwrap();
    assert!(v_up < 64.0, "points above appear higher in the image");
    // 90° hfov: a point at 45° to the left lands on the left image edge.
    let [u_edge, ..] = camera.project([1.0, 1.0, 0.5]).unwrap();
    assert!(close(u_edge, 0.0));
    assert!(camera.project([-1.0, 0.0, 0.5]).is_none(), "behind the camera");
    let tilted = CameraSpec { mount: CameraMount { pitch: 0.3, ..camera.mount }, ..camera.clone() };
    let [_, v_tilt, _] = tilted.project([2.0, 0.0, 0.5]).unwrap();
    assert!(v_tilt < 64.0, "pitching down moves the horizon up in the image");
}

#[test]
fn camera_validation_names_the_key() {
    let camera = CameraSpec { fx: 0.0, ..CameraSpec::default() };
    assert_eq!(camera.validate().unwrap_err().key, "fx");
    let mut camera = CameraSpec::default();
    camera.mount.pitch = f64::INFINITY;
    assert_eq!(camera.validate().unwrap_err().key, "mount.pitch");
    let cameras = vec![CameraSpec::default(), CameraSpec::default()];
    assert_eq!(data::camera::validate_cameras(&cameras).unwrap_err().key, "cameras[1].name");
}
