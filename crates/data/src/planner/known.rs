//! `KnownMap`: the three-state map (free / occupied / unknown) the robot accumulates from what it
//! has seen, with a capped distance field over its known obstacles.

use super::distance::CappedDistance;
use super::map2::Map2;
use crate::pose::Pose2;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Cell {
    Unknown,
    Free,
    Occupied,
}

/// The robot's receptive field in its own frame, metres: `[x_min, x_max] × [y_min, y_max]`.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReceptiveField {
    pub x_min: f64,
    pub x_max: f64,
    pub y_min: f64,
    pub y_max: f64,
}

impl ReceptiveField {
    /// Largest `t ≥ 0` with `t · (dx, dy)` inside the field (robot-frame unit direction).
    fn reach(&self, dx: f64, dy: f64) -> f64 {
        let bound = |d: f64, lo: f64, hi: f64| {
            if d > 1e-12 {
                hi / d
            } else if d < -1e-12 {
                lo / d
            } else {
                f64::INFINITY
            }
        };
        bound(dx, self.x_min, self.x_max).min(bound(dy, self.y_min, self.y_max))
    }
}

/// What the robot knows of the static map. Unknown cells are treated as free by the planner.
#[derive(Debug, Clone)]
pub struct KnownMap {
    cells: Map2<Cell>,
    distance: CappedDistance,
    /// Bounding box `[ix0, iy0, ix1, iy1]` (inclusive) of distance changes since the last
    /// [`KnownMap::take_changed`], or `None`.
    changed: Option<[usize; 4]>,
}

impl KnownMap {
    /// All unknown, over the geometry of `like`; the distance field is capped at `cap` metres.
    pub fn new<T>(like: &Map2<T>, cap: f64) -> Self {
        Self {
            cells: like.same_shape(Cell::Unknown),
            distance: CappedDistance::new(like, cap),
            changed: None,
        }
    }

    pub fn cells(&self) -> &Map2<Cell> {
        &self.cells
    }

    /// Distance to the nearest known obstacle, capped (unknown counts as free).
    pub fn distance(&self) -> &Map2<f64> {
        self.distance.map()
    }

    /// Cells whose distance changed since the last call, as an inclusive bounding box.
    pub fn take_changed(&mut self) -> Option<[usize; 4]> {
        self.changed.take()
    }

    /// Integrates one observation from `pose`: `rays` rays cast over 360° through the true map
    /// `truth` (occupied = `true`), each stopping at the first occupied cell (marked occupied) or
    /// at the edge of `field`; the cells they cross are marked free. Returns the number of newly
    /// known obstacles.
    pub fn observe(
        &mut self,
        pose: &Pose2,
        truth: &Map2<bool>,
        field: &ReceptiveField,
        rays: usize,
    ) -> usize {
        let Some(start) = truth.cell_of([pose.x, pose.y]) else { return 0 };
        let r = truth.resolution;
        let (sin_yaw, cos_yaw) = pose.yaw.sin_cos();
        let mut added = 0;
        for i in 0..rays {
            let angle = i as f64 * std::f64::consts::TAU / rays as f64;
            let (s, c) = angle.sin_cos();
            let reach = field.reach(c, s);
            let world = [cos_yaw * c - sin_yaw * s, sin_yaw * c + cos_yaw * s];
            added += self.cast(truth, [pose.x, pose.y], start, world, reach, r);
        }
        added
    }

    /// Amanatides–Woo traversal from `origin` (in cell `start`) along unit `dir` for `reach` m.
    fn cast(
        &mut self,
        truth: &Map2<bool>,
        origin: [f64; 2],
        start: (usize, usize),
        dir: [f64; 2],
        reach: f64,
        r: f64,
    ) -> usize {
        let (ix, iy) = (start.0 as isize, start.1 as isize);
        let step = |d: f64| if d > 0.0 { 1 } else { -1 };
        let (sx, sy) = (step(dir[0]), step(dir[1]));
        let boundary = |i: isize, s: isize, o: f64, p: f64| o + (i + isize::from(s > 0)) as f64 * r - p;
        let t_to = |dist: f64, d: f64| if d.abs() < 1e-12 { f64::INFINITY } else { dist / d };
        let mut t_max_x = t_to(boundary(ix, sx, truth.origin[0], origin[0]), dir[0]);
        let mut t_max_y = t_to(boundary(iy, sy, truth.origin[1], origin[1]), dir[1]);
        let (dt_x, dt_y) = (t_to(r, dir[0].abs()), t_to(r, dir[1].abs()));
        // Steps left before the ray leaves the map along each axis; cells by linear index.
        let (w, h) = (truth.width as isize, truth.height as isize);
        let mut left_x = if sx > 0 { w - 1 - ix } else { ix };
        let mut left_y = if sy > 0 { h - 1 - iy } else { iy };
        let mut index = (iy * w + ix) as usize;
        let mut t = 0.0;
        loop {
            if t > reach {
                return 0;
            }
            if truth.cells[index] {
                if self.cells.cells[index] == Cell::Occupied {
                    return 0;
                }
                self.cells.cells[index] = Cell::Occupied;
                let (cx, cy) = (index % truth.width, index / truth.width);
                self.distance.add_obstacle(cx, cy);
                self.mark_changed(cx, cy);
                return 1;
            }
            self.cells.cells[index] = Cell::Free;
            if t_max_x < t_max_y {
                if left_x == 0 {
                    return 0;
                }
                left_x -= 1;
                t = t_max_x;
                t_max_x += dt_x;
                index = (index as isize + sx) as usize;
            } else {
                if left_y == 0 {
                    return 0;
                }
                left_y -= 1;
                t = t_max_y;
                t_max_y += dt_y;
                index = (index as isize + sy * w) as usize;
            }
        }
    }

    fn mark_changed(&mut self, ix: usize, iy: usize) {
        let reach = (self.distance.cap() / self.cells.resolution).ceil() as usize;
        let (w, h) = (self.cells.width, self.cells.height);
        let b = [
            ix.saturating_sub(reach),
            iy.saturating_sub(reach),
            (ix + reach).min(w - 1),
            (iy + reach).min(h - 1),
        ];
        self.changed = Some(match self.changed {
            None => b,
            Some(c) => [c[0].min(b[0]), c[1].min(b[1]), c[2].max(b[2]), c[3].max(b[3])],
        });
    }
}
