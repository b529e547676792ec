//! `Map2`: a 2D raster over the world plane (row-major, `y` rows, `x` columns) and the
//! traversability map built from height slices.

/// A 2D raster in the world frame. Cell `(ix, iy)` covers
/// `[origin_x + ix·res, origin_x + (ix+1)·res) × [origin_y + iy·res, ...)`; storage is row-major
/// with `iy` the row: `index = iy · width + ix`.
#[derive(Debug, Clone, PartialEq)]
pub struct Map2<T> {
    pub origin: [f64; 2],
    pub resolution: f64,
    pub width: usize,
    pub height: usize,
    pub cells: Vec<T>,
}

impl<T: Clone> Map2<T> {
    /// A map filled with `value`.
    pub fn filled(origin: [f64; 2], resolution: f64, width: usize, height: usize, value: T) -> Self {
        Self { origin, resolution, width, height, cells: vec![value; width * height] }
    }
}

impl<T: Copy> Map2<T> {
    pub fn get(&self, ix: usize, iy: usize) -> T {
        self.cells[iy * self.width + ix]
    }

    pub fn set(&mut self, ix: usize, iy: usize, value: T) {
        self.cells[iy * self.width + ix] = value;
    }

    /// Value of the cell holding world point `p`, or `None` outside the map.
    pub fn at(&self, p: [f64; 2]) -> Option<T> {
        self.cell_of(p).map(|(ix, iy)| self.get(ix, iy))
    }
}

impl<T> Map2<T> {
    /// A map of the same geometry filled with `value`.
    pub fn same_shape<U: Clone>(&self, value: U) -> Map2<U> {
        Map2::filled(self.origin, self.resolution, self.width, self.height, value)
    }

    /// Cell holding world point `p`, or `None` outside the map (or not finite).
    pub fn cell_of(&self, p: [f64; 2]) -> Option<(usize, usize)> {
        let fx = (p[0] - self.origin[0]) / self.resolution;
        let fy = (p[1] - self.origin[1]) / self.resolution;
        // Truncation is the floor for non-negative values; NaN fails the comparisons.
        if fx >= 0.0 && fy >= 0.0 {
            let (ix, iy) = (fx as usize, fy as usize);
            if ix < self.width && iy < self.height {
                return Some((ix, iy));
            }
        }
        None
    }

    /// World position of the centre of cell `(ix, iy)`.
    pub fn center(&self, ix: usize, iy: usize) -> [f64; 2] {
        [
            self.origin[0] + (ix as f64 + 0.5) * self.resolution,
            self.origin[1] + (iy as f64 + 0.5) * self.resolution,
        ]
    }

    /// World extent `[x_min, y_min, x_max, y_max]`.
    pub fn bounds(&self) -> [f64; 4] {
        [
            self.origin[0],
            self.origin[1],
            self.origin[0] + self.width as f64 * self.resolution,
            self.origin[1] + self.height as f64 * self.resolution,
        ]
    }
}

/// The paper's traversability map: `O_trav(x, y) = ⋁_{k=0}^{⌊z_limit/Δz⌋−1} o_k(x, y)`, the OR of
/// the height slices below `z_limit`. `slices[k]` is the occupancy of `[kΔz, (k+1)Δz)`; all share
/// one geometry. `true` = occupied (not traversable).
pub fn traversability(slices: &[Map2<bool>], dz: f64, z_limit: f64) -> Map2<bool> {
    assert!(!slices.is_empty(), "traversability needs at least one slice");
    let used = ((z_limit / dz + 1e-9).floor() as usize).min(slices.len());
    let mut map = slices[0].same_shape(false);
    for slice in &slices[..used] {
        for (out, &occupied) in map.cells.iter_mut().zip(&slice.cells) {
            *out |= occupied;
        }
    }
    map
}
