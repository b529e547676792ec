//! Left–right mirror augmentation of navigation rows (`[stage].mirror`): a step as it would be
//! in the mirror image of its world. In the robot frame (x forward, y left) every lateral
//! quantity changes sign, so a mirrored row has its frames flipped horizontally, its occupancy's
//! y cells reversed, the restated goal's y and each waypoint's `y` and `θ` negated, and "left"
//! and "right" swapped in its instruction. This is exact for a camera rig that is its own mirror
//! image (each camera on the robot's x axis, looking along it without roll, principal point
//! centred) and an occupancy grid symmetric in y; `check_mirrorable` refuses the others.

use data::camera::CameraSpec;
use data::grid::GridSpec;
use image::RgbImage;

/// Why a dataset's rig or grid cannot be mirrored; `None` when it can.
pub fn check_mirrorable(cameras: &[CameraSpec], grid: &GridSpec) -> Option<String> {
    for c in cameras {
        let m = &c.mount;
        if m.y != 0.0 || m.yaw != 0.0 || m.roll != 0.0 || c.cx != f64::from(c.width) / 2.0 {
            return Some(format!(
                "camera `{}` is not its own mirror image (needs mount y = yaw = roll = 0 and cx = width / 2, got y = {}, yaw = {}, roll = {}, cx = {} for width {})",
                c.name, m.y, m.yaw, m.roll, c.cx, c.width
            ));
        }
    }
    if grid.y.min != -grid.y.max {
        return Some(format!(
            "the occupancy grid's y range [{}, {}] is not symmetric",
            grid.y.min, grid.y.max
        ));
    }
    None
}

/// The instruction in the mirror: every word "left" and "right" swapped, capitals kept.
pub fn mirror_words(text: &str) -> String {
    let mut out = String::with_capacity(text.len() + 8);
    let mut word = String::new();
    let flush = |word: &mut String, out: &mut String| {
        out.push_str(match word.as_str() {
            "left" => "right",
            "right" => "left",
            "Left" => "Right",
            "Right" => "Left",
            "LEFT" => "RIGHT",
            "RIGHT" => "LEFT",
            other => other,
        });
        word.clear();
    };
    for ch in text.chars() {
        if ch.is_alphanumeric() {
            word.push(ch);
        } else {
            flush(&mut word, &mut out);
            out.push(ch);
        }
    }
    flush(&mut word, &mut out);
    out
}

/// A frame in the mirror: flipped horizontally.
pub fn mirror_frame(image: &RgbImage) -> RgbImage {
    image::imageops::flip_horizontal(image)
}

/// Dense grids `[.., Z, X, Y]` (row-major) in the mirror: each run of `ny` y cells reversed.
pub fn mirror_dense_y(dense: &mut [f32], ny: usize) {
    for run in dense.chunks_exact_mut(ny) {
        run.reverse();
    }
}

/// A point `[x, y]` of the robot frame in the mirror: `y` negated.
pub fn mirror_point([x, y]: [f64; 2]) -> [f64; 2] {
    [x, -y]
}

/// A waypoint `[x, y, θ]` of the robot frame in the mirror: `y` and `θ` negated.
pub fn mirror_waypoint([x, y, theta]: [f32; 3]) -> [f32; 3] {
    [x, -y, -theta]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn left_and_right_swap_as_whole_words() {
        assert_eq!(
            mirror_words("Go 3 m to your left, then Right; bright lights, leftover rightmost. LEFT"),
            "Go 3 m to your right, then Left; bright lights, leftover rightmost. RIGHT"
        );
        assert_eq!(mirror_words(&mirror_words("turn left at the right door")), "turn left at the right door");
    }

    #[test]
    fn dense_grids_reverse_their_y_runs() {
        let mut dense: Vec<f32> = (0..12).map(|v| v as f32).collect();
        mirror_dense_y(&mut dense, 3);
        assert_eq!(dense, [2., 1., 0., 5., 4., 3., 8., 7., 6., 11., 10., 9.]);
    }

    /// What the mirror transforms stand for: the robot at `(x, −y, −yaw)` in the world reflected
    /// about its x axis sees the flipped depth image and the y-reversed occupancy.
    #[test]
    fn the_mirrored_step_is_the_step_in_the_mirrored_world() {
        use data::grid::AxisSpec;
        use data::pose::Pose2;
        use data::world::{Person, VoxelWorld, crop_occupancy, material, render};
        let (brick, carpet) = (material("brick"), material("carpet"));
        let boxes = [
            [1.0, -1.5, 0.0, 1.6, -0.4, 1.2],
            [2.2, 0.3, 0.0, 2.5, 1.9, 0.8],
            [0.4, 0.9, 0.0, 0.7, 1.3, 1.6],
        ];
        let world = |sign: f64| {
            let axis = AxisSpec::new(-4.0, 4.0, 0.1);
            let mut w = VoxelWorld::new(axis, axis, AxisSpec::new(0.0, 2.0, 0.1), carpet);
            for [x0, y0, z0, x1, y1, z1] in boxes {
                let (a, b) = if sign > 0.0 { (y0, y1) } else { (-y1, -y0) };
                w.fill_box([x0, a, z0, x1, b, z1], brick, 0);
            }
            w
        };
        let (plain, mirrored) = (world(1.0), world(-1.0));
        let camera = CameraSpec::default();
        let grid = GridSpec::default();
        let pose = Pose2 { x: -0.5, y: 0.3, yaw: 0.2 };
        let seen = Pose2 { x: pose.x, y: -pose.y, yaw: -pose.yaw };
        let person = |y: f64| Person { position: [1.5, y], radius: 0.25, height: 1.7 };
        let (a, b) = (
            render(&plain, &camera, &pose, &[person(0.8)]),
            render(&mirrored, &camera, &seen, &[person(-0.8)]),
        );
        let w = camera.width as usize;
        let flipped: Vec<f32> = a.depth.chunks_exact(w).flat_map(|row| row.iter().rev().copied()).collect();
        let finite = b.depth.iter().filter(|d| d.is_finite()).count();
        assert!(finite > b.depth.len() / 2, "the boxes fill the view");
        let worst = flipped
            .iter()
            .zip(&b.depth)
            .map(|(p, q)| if p == q { 0.0 } else { (p - q).abs() })
            .fold(0.0, f32::max);
        assert!(worst < 1e-3, "depth differs by {worst} m");
        let mut dense = crop_occupancy(&plain, &pose, &grid, &[person(0.8)]).to_dense();
        assert!(dense.iter().any(|&v| v > 0.0));
        mirror_dense_y(&mut dense, grid.shape_zxy()[2]);
        assert_eq!(dense, crop_occupancy(&mirrored, &seen, &grid, &[person(-0.8)]).to_dense());
    }

    #[test]
    fn an_asymmetric_rig_or_grid_is_named() {
        let front = CameraSpec::default();
        let grid = GridSpec::default();
        assert_eq!(check_mirrorable(std::slice::from_ref(&front), &grid), None);
        let mut side = front.clone();
        side.name = "left".into();
        side.mount.yaw = 1.2;
        let why = check_mirrorable(&[front.clone(), side], &grid).unwrap();
        assert!(why.contains("`left`") && why.contains("yaw = 1.2"), "{why}");
        let mut skew = grid;
        skew.y.min = -1.0;
        assert!(check_mirrorable(&[front], &skew).unwrap().contains("not symmetric"));
    }
}
