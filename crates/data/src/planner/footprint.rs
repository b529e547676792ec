//! The robot footprint: an oriented rectangle of length `L` (along x) and width `W` (along y)
//! centred on the robot pose, and its geometry against maps and discs.

use super::map2::Map2;
use crate::pose::Pose2;

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Footprint {
    /// Length along the robot's x axis, metres.
    pub length: f64,
    /// Width along the robot's y axis, metres.
    pub width: f64,
}

impl Footprint {
    /// Corners in the robot frame: front-left, front-right, rear-right, rear-left.
    pub fn corners_body(&self) -> [[f64; 2]; 4] {
        let (hl, hw) = (self.length / 2.0, self.width / 2.0);
        [[hl, hw], [hl, -hw], [-hl, -hw], [-hl, hw]]
    }

    /// Corners in the world frame at `pose`.
    pub fn corners(&self, pose: &Pose2) -> [[f64; 2]; 4] {
        self.corners_body().map(|c| pose.transform_point(c))
    }

    /// Radius of the circle through the corners.
    pub fn circumscribed_radius(&self) -> f64 {
        (self.length / 2.0).hypot(self.width / 2.0)
    }

    /// Distance from the rectangle at `pose` to world point `p` (0 inside).
    pub fn distance_to_point(&self, pose: &Pose2, p: [f64; 2]) -> f64 {
        let [bx, by] = pose.inverse_transform_point(p);
        let dx = (bx.abs() - self.length / 2.0).max(0.0);
        let dy = (by.abs() - self.width / 2.0).max(0.0);
        dx.hypot(dy)
    }

    /// Whether the rectangle at `pose` overlaps an occupied cell of `occupied` or leaves the
    /// map. `clearance` is the map's distance field (metres to the nearest occupied cell
    /// centre): a centre farther than the circumscribed radius plus half a cell diagonal from
    /// every obstacle is free without looking at cells.
    pub fn collides(&self, pose: &Pose2, occupied: &Map2<bool>, clearance: &Map2<f64>) -> bool {
        let half_diagonal = occupied.resolution * std::f64::consts::FRAC_1_SQRT_2;
        let corners = self.corners(pose);
        let [x0, y0, x1, y1] = occupied.bounds();
        if corners.iter().any(|c| c[0] < x0 || c[1] < y0 || c[0] >= x1 || c[1] >= y1) {
            return true;
        }
        match clearance.at([pose.x, pose.y]) {
            Some(d) if d > self.circumscribed_radius() + half_diagonal => return false,
            None => return true,
            _ => {}
        }
        self.overlapping_cells(pose, occupied).any(|(ix, iy)| occupied.get(ix, iy))
    }

    /// Cells of `map` whose squares overlap the rectangle at `pose` (separating-axis test).
    pub fn overlapping_cells<'a, T>(
        &'a self,
        pose: &'a Pose2,
        map: &'a Map2<T>,
    ) -> impl Iterator<Item = (usize, usize)> + 'a {
        let corners = self.corners(pose);
        let r = map.resolution;
        let lo = |i: usize| corners.iter().map(|c| c[i]).fold(f64::INFINITY, f64::min);
        let hi = |i: usize| corners.iter().map(|c| c[i]).fold(f64::NEG_INFINITY, f64::max);
        let cell =
            |v: f64, o: f64, n: usize| (((v - o) / r).floor().max(0.0) as usize).min(n.saturating_sub(1));
        let (ix0, ix1) = (cell(lo(0), map.origin[0], map.width), cell(hi(0), map.origin[0], map.width));
        let (iy0, iy1) = (cell(lo(1), map.origin[1], map.height), cell(hi(1), map.origin[1], map.height));
        let (s, c) = pose.yaw.sin_cos();
        let (hl, hw) = (self.length / 2.0, self.width / 2.0);
        (iy0..=iy1).flat_map(move |iy| (ix0..=ix1).map(move |ix| (ix, iy))).filter(move |&(ix, iy)| {
            let [cx, cy] = map.center(ix, iy);
            let (dx, dy) = (cx - pose.x, cy - pose.y);
            let h = r / 2.0;
            // Rectangle axes: project the square (half size h) onto them.
            let along = (c * dx + s * dy).abs() - h * (c.abs() + s.abs());
            let across = (-s * dx + c * dy).abs() - h * (s.abs() + c.abs());
            // Square axes (world x, y): project the rectangle onto them.
            let world_x = dx.abs() - (hl * c.abs() + hw * s.abs()) - h;
            let world_y = dy.abs() - (hl * s.abs() + hw * c.abs()) - h;
            along < hl && across < hw && world_x < 0.0 && world_y < 0.0
        })
    }
}
