//! Euclidean distance fields.
//!
//! * [`edt`]: the exact Euclidean distance transform (Felzenszwalb & Huttenlocher, "Distance
//!   Transforms of Sampled Functions", 2012) with `scipy.ndimage.distance_transform_edt`
//!   semantics: every non-zero (`true`) element gets its distance to the nearest zero (`false`)
//!   element, zeros get 0; per-axis sampling.
//! * [`clearance`]: distance to the nearest obstacle in metres for an occupancy map.
//! * [`CappedDistance`]: the same distance capped at a radius and updated incrementally as
//!   obstacles are added (distances only shrink), for the planner's growing known map.

use super::map2::Map2;

/// Stand-in for infinity inside the transform, as in the reference code (avoids ∞ − ∞).
const BIG: f64 = 1e20;

/// One-dimensional squared distance transform: `d[q] = min_p ((q − p)² + f[p])`.
/// `v` and `z` are scratch buffers of at least `f.len()` and `f.len() + 1`.
pub fn dt1d(f: &[f64], d: &mut [f64], v: &mut [usize], z: &mut [f64]) {
    let n = f.len();
    if n == 0 {
        return;
    }
    let mut k = 0;
    v[0] = 0;
    z[0] = f64::NEG_INFINITY;
    z[1] = f64::INFINITY;
    for q in 1..n {
        let qf = q as f64;
        // z[0] = -∞ ends the loop at k = 0 at the latest.
        let s = loop {
            let vk = v[k] as f64;
            let s = ((f[q] + qf * qf) - (f[v[k]] + vk * vk)) / (2.0 * qf - 2.0 * vk);
            if s > z[k] {
                break s;
            }
            k -= 1;
        };
        k += 1;
        v[k] = q;
        z[k] = s;
        z[k + 1] = f64::INFINITY;
    }
    k = 0;
    for (q, out) in d.iter_mut().enumerate().take(n) {
        while z[k + 1] < q as f64 {
            k += 1;
        }
        let diff = q as f64 - v[k] as f64;
        *out = diff * diff + f[v[k]];
    }
}

/// Exact Euclidean distance transform of a row-major `rows × cols` mask, scipy semantics:
/// `true` elements get the distance to the nearest `false` element, with `sampling =
/// [row spacing, column spacing]`. With no `false` element at all every distance is
/// `f64::INFINITY`.
pub fn edt(mask: &[bool], rows: usize, cols: usize, sampling: [f64; 2]) -> Vec<f64> {
    assert_eq!(mask.len(), rows * cols, "mask is not rows × cols");
    if !mask.iter().any(|&m| !m) {
        return vec![f64::INFINITY; mask.len()];
    }
    let [h_row, h_col] = sampling;
    let n = rows.max(cols);
    let (mut f, mut d, mut v, mut z) = (vec![0.0; n], vec![0.0; n], vec![0usize; n], vec![0.0; n + 1]);
    let mut grid: Vec<f64> = mask.iter().map(|&m| if m { BIG } else { 0.0 }).collect();
    // Along each row (axis 1, column spacing).
    for r in 0..rows {
        let row = &mut grid[r * cols..(r + 1) * cols];
        if row.iter().all(|&x| x >= BIG) {
            continue;
        }
        for (fi, &x) in f.iter_mut().zip(row.iter()) {
            *fi = x / (h_col * h_col);
        }
        dt1d(&f[..cols], &mut d[..cols], &mut v, &mut z);
        for (out, &di) in row.iter_mut().zip(&d[..cols]) {
            *out = di * h_col * h_col;
        }
    }
    // Along each column (axis 0, row spacing).
    for c in 0..cols {
        for r in 0..rows {
            f[r] = grid[r * cols + c] / (h_row * h_row);
        }
        dt1d(&f[..rows], &mut d[..rows], &mut v, &mut z);
        for r in 0..rows {
            grid[r * cols + c] = d[r] * h_row * h_row;
        }
    }
    grid.iter().map(|&x| x.sqrt()).collect()
}

/// Distance in metres from every cell centre to the nearest occupied cell centre (0 on
/// obstacles). A map without obstacles is `f64::INFINITY` everywhere.
pub fn clearance(occupied: &Map2<bool>) -> Map2<f64> {
    let free: Vec<bool> = occupied.cells.iter().map(|&o| !o).collect();
    let r = occupied.resolution;
    let cells = edt(&free, occupied.height, occupied.width, [r, r]);
    Map2 { origin: occupied.origin, resolution: r, width: occupied.width, height: occupied.height, cells }
}

/// Distance to the nearest obstacle cell centre, in metres, exact below `cap` and equal to `cap`
/// at or beyond it. Obstacles can only be added; each addition updates the cells within `cap`.
#[derive(Debug, Clone)]
pub struct CappedDistance {
    cap: f64,
    distance: Map2<f64>,
    /// Offsets `(dx, dy)` within the cap radius with their metric distance, nearest first.
    disc: Vec<(isize, isize, f64)>,
}

impl CappedDistance {
    /// An obstacle-free field over the geometry of `like`.
    pub fn new<T>(like: &Map2<T>, cap: f64) -> Self {
        let r = like.resolution;
        let reach = (cap / r).ceil() as isize;
        let mut disc = Vec::new();
        for dy in -reach..=reach {
            for dx in -reach..=reach {
                let d = ((dx * dx + dy * dy) as f64).sqrt() * r;
                if d < cap {
                    disc.push((dx, dy, d));
                }
            }
        }
        disc.sort_by(|a, b| a.2.total_cmp(&b.2));
        let distance = Map2::filled(like.origin, r, like.width, like.height, cap);
        Self { cap, distance, disc }
    }

    pub fn cap(&self) -> f64 {
        self.cap
    }

    /// Marks cell `(ix, iy)` as an obstacle.
    pub fn add_obstacle(&mut self, ix: usize, iy: usize) {
        if self.distance.get(ix, iy) == 0.0 {
            return;
        }
        let (w, h) = (self.distance.width as isize, self.distance.height as isize);
        for &(dx, dy, d) in &self.disc {
            let (x, y) = (ix as isize + dx, iy as isize + dy);
            if x >= 0 && y >= 0 && x < w && y < h {
                let cell = &mut self.distance.cells[(y * w + x) as usize];
                if d < *cell {
                    *cell = d;
                }
            }
        }
    }

    /// The capped distance field.
    pub fn map(&self) -> &Map2<f64> {
        &self.distance
    }
}
