//! Pictures of the closed loop: per episode the top-down map with the reference path, the agent's
//! path and its collisions; predicted against ground-truth occupancy side by side.

use data::draw::{line, square};
use data::generate::PreparedScene;
use data::occupancy::OccupancyGrid;
use data::pose::Pose2;
use image::{Rgb, RgbImage};

use super::record::ClosedLoopRecord;

const FREE: Rgb<u8> = Rgb([255, 255, 255]);
const WALL: Rgb<u8> = Rgb([90, 90, 90]);
const REFERENCE: Rgb<u8> = Rgb([40, 170, 60]);
const AGENT: Rgb<u8> = Rgb([30, 80, 220]);
const COLLISION: Rgb<u8> = Rgb([230, 30, 30]);
const START: Rgb<u8> = Rgb([0, 0, 0]);
const GOAL: Rgb<u8> = Rgb([240, 140, 0]);

/// The scene's traversability map (obstacles grey, x to the right, y up) at a scale that makes
/// the longer side at least 400 pixels, with the reference path (green), the agent's control-rate
/// path `poses` (blue), its collisions (red), the start (black) and the goal (orange).
pub fn episode_picture(scene: &PreparedScene, record: &ClosedLoopRecord, poses: &[Pose2]) -> RgbImage {
    let map = &scene.planner.occupied;
    let scale = 400usize.div_ceil(map.width.max(map.height).max(1)) as u32;
    let (w, h) = (map.width as u32 * scale, map.height as u32 * scale);
    let mut img = RgbImage::from_pixel(w, h, FREE);
    for iy in 0..map.height {
        for ix in 0..map.width {
            if map.get(ix, iy) {
                square_cell(&mut img, ix as u32 * scale, h - (iy as u32 + 1) * scale, scale);
            }
        }
    }
    let to_px = |p: [f64; 2]| {
        let fx = (p[0] - map.origin[0]) / map.resolution * f64::from(scale);
        let fy = (p[1] - map.origin[1]) / map.resolution * f64::from(scale);
        (fx.floor() as i64, i64::from(h) - 1 - fy.floor() as i64)
    };
    let polyline = |img: &mut RgbImage, points: &[[f64; 2]], color| {
        for pair in points.windows(2) {
            line(img, to_px(pair[0]), to_px(pair[1]), color);
        }
    };
    let input = &record.metrics_input;
    polyline(&mut img, &input.reference_path, REFERENCE);
    let path: Vec<[f64; 2]> = poses.iter().map(|p| [p.x, p.y]).collect();
    polyline(&mut img, &path, AGENT);
    for &c in &record.collision_points {
        square(&mut img, to_px(c), 3, COLLISION);
    }
    square(&mut img, to_px(input.agent_path[0]), 3, START);
    if let Some(&goal) = input.reference_path.last() {
        square(&mut img, to_px(goal), 4, GOAL);
    }
    img
}

fn square_cell(img: &mut RgbImage, x0: u32, y0: u32, scale: u32) {
    for y in y0..y0 + scale {
        for x in x0..x0 + scale {
            img.put_pixel(x, y, WALL);
        }
    }
}

/// Predicted (left) and ground-truth (right) occupancy, top-down (forward up), 8 pixels apart.
pub fn occupancy_pair(predicted: &OccupancyGrid, truth: &OccupancyGrid) -> RgbImage {
    let (a, b) = (predicted.top_down_image(3), truth.top_down_image(3));
    let gap = 8;
    let mut img =
        RgbImage::from_pixel(a.width() + gap + b.width(), a.height().max(b.height()), Rgb([200, 200, 200]));
    image::imageops::replace(&mut img, &a, 0, 0);
    image::imageops::replace(&mut img, &b, i64::from(a.width() + gap), 0);
    img
}
