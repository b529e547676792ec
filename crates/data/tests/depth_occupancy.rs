//! Depth to occupancy: RANSAC on a known plane, flat floors, rendered scenes against the
//! simulator's ground truth, fusion, and bad input.

use data::realworld::{
    DepthError, DepthFrame, DepthImage, DepthOccupancyConfig, depth_to_occupancy, fit_plane,
};
use data::rng::Rng;
use data::world::{IndoorConfig, VoxelWorld, crop_occupancy, generate_indoor, render};
use data::{AxisSpec, CameraMount, CameraSpec, GridSpec, OccupancyGrid, Pose2};

fn camera() -> CameraSpec {
    CameraSpec::from_hfov(
        "front",
        96,
        72,
        90f64.to_radians(),
        CameraMount { z: 0.6, pitch: 0.25, ..Default::default() },
    )
}

fn depth_of(world: &VoxelWorld, camera: &CameraSpec, pose: &Pose2) -> DepthImage {
    let frame = render(world, camera, pose, &[]);
    DepthImage { width: camera.width, height: camera.height, depth: frame.depth }
}

#[test]
fn ransac_recovers_a_known_plane_under_outliers() {
    let mut rng = Rng::new(2);
    // z = 0.02 + 0.05 x, 60 % inliers with 5 mm noise, 40 % outliers above it.
    let points: Vec<[f64; 3]> = (0..1000)
        .map(|i| {
            let (x, y) = (rng.range(-2.0, 4.0), rng.range(-2.0, 2.0));
            let z = if i % 5 < 3 { 0.02 + 0.05 * x + rng.range(-0.005, 0.005) } else { rng.range(0.1, 1.5) };
            [x, y, z]
        })
        .collect();
    let (plane, inliers) = fit_plane(&points, 200, 0.02, 9).unwrap();
    let want = [-0.05, 0.0, 1.0].map(|v: f64| v / (1.0f64 + 0.0025).sqrt());
    let angle = (plane.normal[0] * want[0] + plane.normal[1] * want[1] + plane.normal[2] * want[2]).acos();
    assert!(angle.to_degrees() < 1.0, "normal {:?}", plane.normal);
    assert!((plane.distance([0.0, 0.0, 0.02])).abs() < 0.005, "offset {}", plane.offset);
    assert!((580..=620).contains(&inliers), "{inliers}");
}

#[test]
fn ground_points_never_become_obstacles_on_a_flat_floor() {
    let world = VoxelWorld::new(
        AxisSpec::new(-10.0, 10.0, 0.05),
        AxisSpec::new(-10.0, 10.0, 0.05),
        AxisSpec::new(0.0, 3.0, 0.1),
        5,
    );
    let cam = camera();
    let pose = Pose2::new(0.0, 0.0, 0.3);
    let image = depth_of(&world, &cam, &pose);
    let labels = depth_to_occupancy(
        &[DepthFrame { image: &image, camera: &cam, pose }],
        &GridSpec::default(),
        &DepthOccupancyConfig::default(),
    )
    .unwrap();
    assert_eq!(labels.occupied.count(), 0);
    assert!(labels.ground_points > 1000 && labels.obstacle_points == 0);
    let g = labels.ground.unwrap();
    assert!(g.normal[2] > 0.999 && g.offset.abs() < 0.01, "the floor plane z = 0: {g:?}");
    assert!(labels.known.count() > 1000, "the floor in view is observed free");
}

/// IoU of the occupied class restricted to the voxels the depth labels observed.
fn visible_iou(predicted: &OccupancyGrid, truth: &OccupancyGrid, known: &OccupancyGrid) -> f64 {
    let (p, t, k) = (predicted.to_dense(), truth.to_dense(), known.to_dense());
    let (mut inter, mut union) = (0.0, 0.0);
    for i in 0..k.len() {
        if k[i] > 0.5 {
            inter += f64::from(p[i] * t[i]);
            union += f64::from((p[i] + t[i]).min(1.0));
        }
    }
    inter / union.max(1.0)
}

#[test]
fn rendered_scenes_match_the_simulator_occupancy_over_the_visible_region() {
    let world = generate_indoor(&IndoorConfig::default(), 4);
    let cam = camera();
    let grid = GridSpec::default();
    let config = DepthOccupancyConfig::default();
    let mut rng = Rng::new(5);
    let mut ious = Vec::new();
    while ious.len() < 4 {
        let r = &world.rooms[rng.below(world.rooms.len() as u64) as usize].bounds;
        let pose = Pose2::new(
            rng.range(r[0] + 0.6, r[2] - 0.6),
            rng.range(r[1] + 0.6, r[3] - 0.6),
            rng.range(-3.0, 3.0),
        );
        if world.occupied_at(pose.x, pose.y, 0.3) {
            continue;
        }
        let image = depth_of(&world, &cam, &pose);
        let frame = DepthFrame { image: &image, camera: &cam, pose };
        let Ok(labels) = depth_to_occupancy(&[frame], &grid, &config) else { continue };
        let truth = crop_occupancy(&world, &pose, &grid, &[]);
        ious.push(visible_iou(&labels.occupied, &truth, &labels.known));
        // Fusing a second frame from a pose one second later sees more.
        let later = Pose2::new(pose.x + 0.3 * pose.yaw.cos(), pose.y + 0.3 * pose.yaw.sin(), pose.yaw + 0.4);
        let second = depth_of(&world, &cam, &later);
        let fused = depth_to_occupancy(
            &[frame, DepthFrame { image: &second, camera: &cam, pose: later }],
            &grid,
            &config,
        )
        .unwrap();
        assert!(fused.known.count() > labels.known.count());
    }
    let mean = ious.iter().sum::<f64>() / ious.len() as f64;
    println!("visible-region IoU per pose {ious:.3?}, mean {mean:.3}");
    assert!(mean > 0.5, "depth labels agree with the simulator where they see: {ious:?}");
}

#[test]
fn bad_depth_is_a_typed_error() {
    let cam = camera();
    let config = DepthOccupancyConfig::default();
    let grid = GridSpec::default();
    let run = |image: &DepthImage| {
        depth_to_occupancy(&[DepthFrame { image, camera: &cam, pose: Pose2::default() }], &grid, &config)
    };
    let small = DepthImage { width: 10, height: 10, depth: vec![1.0; 100] };
    assert!(matches!(run(&small), Err(DepthError::Size { .. })));
    let mut nan = DepthImage { width: 96, height: 72, depth: vec![1.0; 96 * 72] };
    nan.depth[96 * 3 + 7] = f32::NAN;
    assert!(matches!(run(&nan), Err(DepthError::BadDepth { u: 7, v: 3, value }) if value.is_nan()));
    let empty = DepthImage { width: 96, height: 72, depth: vec![0.0; 96 * 72] };
    assert_eq!(run(&empty).unwrap_err(), DepthError::EmptyCloud);
    let short = DepthImage { width: 96, height: 72, depth: vec![1.0; 10] };
    assert!(matches!(run(&short), Err(DepthError::Length { .. })));
}

/// A recording folder rendered from a generated scene: the robot drives straight across a room.
fn record_folder(dir: &std::path::Path) -> (VoxelWorld, Vec<Pose2>) {
    let world = generate_indoor(&IndoorConfig::default(), 4);
    let cam = camera();
    std::fs::create_dir_all(dir.join("depth")).unwrap();
    std::fs::write(dir.join("camera.json"), serde_json::to_string(&cam).unwrap()).unwrap();
    let r = world.rooms[0].bounds;
    let mut lines = String::new();
    let mut poses = Vec::new();
    for k in 0..8 {
        let pose = Pose2::new(r[0] + 0.6 + 0.1 * k as f64, (r[1] + r[3]) / 2.0, 0.2);
        let frame = render(&world, &cam, &pose, &[]);
        let mm = image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_fn(cam.width, cam.height, |u, v| {
            let d = frame.depth[(v * cam.width + u) as usize];
            image::Luma([if d.is_finite() { (d * 1000.0).round().min(65535.0) as u16 } else { 0 }])
        });
        mm.save(dir.join(format!("depth/{k:06}.png"))).unwrap();
        frame.rgb.save(dir.join(format!("rgb{k}.png"))).unwrap();
        let line = serde_json::json!({"time": 0.25 * k as f64, "pose": [pose.x, pose.y, pose.yaw],
                                      "depth": format!("depth/{k:06}.png"), "rgb": format!("rgb{k}.png")});
        lines.push_str(&format!("{line}\n"));
        poses.push(pose);
    }
    std::fs::write(dir.join("frames.jsonl"), lines).unwrap();
    (world, poses)
}

#[test]
fn annotate_depth_turns_a_recording_into_a_dataset() {
    let tmp = tempfile::tempdir().unwrap();
    let folder = tmp.path().join("rec");
    let (world, poses) = record_folder(&folder);
    let out = tmp.path().join("ds");
    let bin = env!("CARGO_BIN_EXE_data");
    let run = std::process::Command::new(bin)
        .args(["annotate-depth", "--fuse-after", "1.0", "--frames"])
        .arg(&folder)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    assert!(data::dataset::validate(&out).is_empty());
    let dataset = data::dataset::Dataset::open(&out).unwrap();
    let episode = dataset.episodes().unwrap().next().unwrap().unwrap();
    assert_eq!(episode.steps.len(), 8);
    // The recorded depth is kept, to the millimetre, with no return as no surface.
    let recorded = depth_of(&world, &dataset.manifest().cameras[0], &poses[0]);
    let stored = dataset.read_depth(&episode.steps[0].depth[0], 0).unwrap();
    assert_eq!(stored.len(), recorded.depth.len());
    for (s, r) in stored.iter().zip(&recorded.depth) {
        assert!(if r.is_finite() { (s - r).abs() <= 1.5e-3 } else { s.is_infinite() }, "{s} against {r}");
    }
    // The labels agree with the simulator where both say occupied.
    let first = dataset.occupancy(episode.steps[0].occupancy.unwrap()).unwrap();
    let truth = crop_occupancy(&world, &poses[0], &GridSpec::default(), &[]);
    let overlap = first.overlap(&truth).unwrap();
    assert!(
        overlap.intersection as f64 > 0.6 * first.count() as f64,
        "most labelled voxels are really occupied"
    );
    // A frame list whose times go back is refused with its line.
    let text = std::fs::read_to_string(folder.join("frames.jsonl")).unwrap();
    let mut lines: Vec<&str> = text.lines().collect();
    lines.swap(2, 3);
    std::fs::write(folder.join("frames.jsonl"), lines.join("\n")).unwrap();
    let bad = std::process::Command::new(bin)
        .args(["annotate-depth", "--frames"])
        .arg(&folder)
        .arg("--out")
        .arg(tmp.path().join("bad"))
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&bad.stderr);
    assert!(
        !bad.status.success()
            && stderr.contains("frames.jsonl: line 4")
            && stderr.contains("does not increase"),
        "{stderr}"
    );
    assert!(!tmp.path().join("bad").exists());
}
