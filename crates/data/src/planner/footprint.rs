//! The robot footprint: an oriented rectangle of length `L` (along x) and width `W` (along y)
//! centred on the robot pose, and its geometry against maps and discs.

use super::map2::Map2;
use crate::pose::{Placement, Pose2};

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Footprint {
    /// Length along the robot's x axis, metres.
    pub length: f64,
    /// Width along the robot's y axis, metres.
    pub width: f64,
}

/// Discs that cover a footprint: up to four, along its length, of one radius.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Cover {
    /// Centres in the robot frame; the first `count` are used.
    pub centres: [[f64; 2]; 4],
    pub count: usize,
    pub radius: f64,
}

impl Footprint {
    /// Corners in the robot frame: front-left, front-right, rear-right, rear-left.
    pub fn corners_body(&self) -> [[f64; 2]; 4] {
        let (hl, hw) = (self.length / 2.0, self.width / 2.0);
        [[hl, hw], [hl, -hw], [-hl, -hw], [-hl, hw]]
    }

    /// Corners in the world frame at `at`.
    pub fn corners(&self, at: &Placement) -> [[f64; 2]; 4] {
        self.corners_body().map(|c| at.to_world(c))
    }

    /// Radius of the circle through the corners.
    pub fn circumscribed_radius(&self) -> f64 {
        (self.length * self.length + self.width * self.width).sqrt() / 2.0
    }

    /// Distance from the rectangle at `pose` to world point `p` (0 inside).
    pub fn distance_to_point(&self, pose: &Pose2, p: [f64; 2]) -> f64 {
        self.distance_to_point_at(&Placement::new(pose), p)
    }

    /// [`Footprint::distance_to_point`] with the pose's rotation computed once.
    pub fn distance_to_point_at(&self, at: &Placement, p: [f64; 2]) -> f64 {
        let [bx, by] = at.to_body(p);
        let dx = (bx.abs() - self.length / 2.0).max(0.0);
        let dy = (by.abs() - self.width / 2.0).max(0.0);
        (dx * dx + dy * dy).sqrt()
    }

    /// Discs covering the rectangle: it is cut into equal pieces along its length (about one
    /// per width, at most four) and each disc circumscribes one piece.
    pub fn cover(&self) -> Cover {
        let count = ((self.length / self.width).ceil() as usize).clamp(1, 4);
        let piece = self.length / count as f64;
        let mut centres = [[0.0; 2]; 4];
        for (i, c) in centres.iter_mut().enumerate().take(count) {
            *c = [-self.length / 2.0 + piece * (i as f64 + 0.5), 0.0];
        }
        let radius = (piece * piece + self.width * self.width).sqrt() / 2.0;
        Cover { centres, count, radius }
    }

    /// Whether every point within `margin` of the rectangle at `at` is provably free, from the
    /// distance field alone: each covering disc (grown by `margin`) is farther from every
    /// obstacle cell than the distance field's cell-centre error (one cell diagonal).
    pub fn clear_by_distance(&self, at: &Placement, clearance: &Map2<f64>, margin: f64) -> bool {
        let diagonal = clearance.resolution * std::f64::consts::SQRT_2;
        if clearance.at([at.x, at.y]).is_some_and(|d| d > self.circumscribed_radius() + margin + diagonal) {
            return true;
        }
        let cover = self.cover();
        cover.centres[..cover.count]
            .iter()
            .all(|&c| clearance.at(at.to_world(c)).is_some_and(|d| d > cover.radius + margin + diagonal))
    }

    /// Whether the rectangle at `pose` overlaps an occupied cell of `occupied` or leaves the
    /// map. `clearance` is the map's distance field (metres between cell centres), which
    /// decides most poses without looking at cells.
    pub fn collides(&self, pose: &Pose2, occupied: &Map2<bool>, clearance: &Map2<f64>) -> bool {
        self.collides_at(&Placement::new(pose), occupied, clearance)
    }

    /// [`Footprint::collides`] with the pose's rotation computed once.
    pub fn collides_at(&self, at: &Placement, occupied: &Map2<bool>, clearance: &Map2<f64>) -> bool {
        let corners = self.corners(at);
        let [x0, y0, x1, y1] = occupied.bounds();
        if corners.iter().any(|c| c[0] < x0 || c[1] < y0 || c[0] >= x1 || c[1] >= y1) {
            return true;
        }
        if self.clear_by_distance(at, clearance, 0.0) {
            return false;
        }
        self.bounding_cells(at, occupied, 0.0)
            .any(|(ix, iy)| occupied.get(ix, iy) && self.overlaps_cell(at, occupied, ix, iy))
    }

    /// Cells of `map` under the bounding box of the rectangle at `at` grown by `grow` metres.
    pub fn bounding_cells<T>(
        &self,
        at: &Placement,
        map: &Map2<T>,
        grow: f64,
    ) -> impl Iterator<Item = (usize, usize)> {
        let corners = self.corners(at);
        let lo = |i: usize| corners.iter().map(|c| c[i]).fold(f64::INFINITY, f64::min) - grow;
        let hi = |i: usize| corners.iter().map(|c| c[i]).fold(f64::NEG_INFINITY, f64::max) + grow;
        let r = map.resolution;
        let cell =
            |v: f64, o: f64, n: usize| (((v - o) / r).floor().max(0.0) as usize).min(n.saturating_sub(1));
        let (ix0, ix1) = (cell(lo(0), map.origin[0], map.width), cell(hi(0), map.origin[0], map.width));
        let (iy0, iy1) = (cell(lo(1), map.origin[1], map.height), cell(hi(1), map.origin[1], map.height));
        (iy0..=iy1).flat_map(move |iy| (ix0..=ix1).map(move |ix| (ix, iy)))
    }

    /// Whether the square of cell `(ix, iy)` of `map` overlaps the rectangle at `at`
    /// (separating-axis test on the rectangle's and the square's axes).
    pub fn overlaps_cell<T>(&self, at: &Placement, map: &Map2<T>, ix: usize, iy: usize) -> bool {
        let [cx, cy] = map.center(ix, iy);
        let (dx, dy) = (cx - at.x, cy - at.y);
        let (s, c) = (at.sin, at.cos);
        let (hl, hw, h) = (self.length / 2.0, self.width / 2.0, map.resolution / 2.0);
        let along = (c * dx + s * dy).abs() - h * (c.abs() + s.abs());
        let across = (-s * dx + c * dy).abs() - h * (s.abs() + c.abs());
        let world_x = dx.abs() - (hl * c.abs() + hw * s.abs()) - h;
        let world_y = dy.abs() - (hl * s.abs() + hw * c.abs()) - h;
        along < hl && across < hw && world_x < 0.0 && world_y < 0.0
    }
}
