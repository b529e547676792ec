//! `OccupancyGrid`: a bit-packed binary voxel grid over a [`GridSpec`] (1 = occupied).
//!
//! Bit layout (also the on-disk layout): voxel with `[Z, X, Y]` linear index `i` is bit `i % 8`
//! (least significant first) of byte `i / 8`. Padding bits of the last byte are always zero.

use std::path::Path;

use image::{Rgb, RgbImage};

use crate::grid::{GridSpec, Voxel};

/// Errors from building or comparing occupancy grids.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum OccupancyError {
    #[error("expected {expected} values for grid [Z, X, Y] = {shape:?}, got {found}")]
    DenseLength { shape: [usize; 3], expected: usize, found: usize },
    #[error("dense value at index {index} is {value}; expected a finite number")]
    NonFinite { index: usize, value: f32 },
    #[error("expected {expected} packed bytes, got {found}")]
    PackedLength { expected: usize, found: usize },
    #[error("padding bits of the last packed byte are set (byte value {0:#04x})")]
    PaddingBits(u8),
    #[error("grids have different specs: {0:?} vs {1:?}")]
    SpecMismatch(Box<GridSpec>, Box<GridSpec>),
}

/// Intersection and union counts of the occupied voxels of two grids; add them up over a split
/// and take [`Overlap::iou`] for the accumulated IoU.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Overlap {
    pub intersection: u64,
    pub union: u64,
}

impl Overlap {
    /// `intersection / union`; 1.0 when both grids are empty (they agree everywhere).
    pub fn iou(&self) -> f64 {
        if self.union == 0 { 1.0 } else { self.intersection as f64 / self.union as f64 }
    }
}

impl std::ops::AddAssign for Overlap {
    fn add_assign(&mut self, other: Self) {
        self.intersection += other.intersection;
        self.union += other.union;
    }
}

/// A binary occupancy grid, one bit per voxel.
#[derive(Debug, Clone, PartialEq)]
pub struct OccupancyGrid {
    spec: GridSpec,
    bits: Vec<u8>,
}

impl OccupancyGrid {
    /// An empty (all free) grid.
    pub fn new(spec: GridSpec) -> Self {
        Self { bits: vec![0; spec.packed_bytes()], spec }
    }

    /// A grid from its packed bytes (the on-disk layout).
    pub fn from_packed(spec: GridSpec, bits: Vec<u8>) -> Result<Self, OccupancyError> {
        let expected = spec.packed_bytes();
        if bits.len() != expected {
            return Err(OccupancyError::PackedLength { expected, found: bits.len() });
        }
        let used = spec.voxel_count() % 8;
        if used != 0 {
            let last = bits[expected - 1];
            if last >> used != 0 {
                return Err(OccupancyError::PaddingBits(last));
            }
        }
        Ok(Self { spec, bits })
    }

    /// A grid from a dense `[Z, X, Y]` buffer: values ≥ 0.5 are occupied.
    pub fn from_dense(spec: GridSpec, dense: &[f32]) -> Result<Self, OccupancyError> {
        let expected = spec.voxel_count();
        if dense.len() != expected {
            return Err(OccupancyError::DenseLength {
                shape: spec.shape_zxy(),
                expected,
                found: dense.len(),
            });
        }
        let mut grid = Self::new(spec);
        for (index, &value) in dense.iter().enumerate() {
            if !value.is_finite() {
                return Err(OccupancyError::NonFinite { index, value });
            }
            if value >= 0.5 {
                grid.bits[index / 8] |= 1 << (index % 8);
            }
        }
        Ok(grid)
    }

    /// Writes the grid as a dense `[Z, X, Y]` buffer of 0.0 / 1.0 into `out`.
    pub fn write_dense(&self, out: &mut [f32]) -> Result<(), OccupancyError> {
        let expected = self.spec.voxel_count();
        if out.len() != expected {
            return Err(OccupancyError::DenseLength {
                shape: self.spec.shape_zxy(),
                expected,
                found: out.len(),
            });
        }
        for (chunk, &byte) in out.chunks_mut(8).zip(&self.bits) {
            chunk.copy_from_slice(&BYTE_TO_DENSE[usize::from(byte)][..chunk.len()]);
        }
        Ok(())
    }

    /// The grid as a dense `[Z, X, Y]` buffer of 0.0 / 1.0.
    pub fn to_dense(&self) -> Vec<f32> {
        let mut out = vec![0.0; self.spec.voxel_count()];
        self.write_dense(&mut out).expect("buffer sized from the grid's own spec");
        out
    }

    pub fn spec(&self) -> &GridSpec {
        &self.spec
    }

    /// The packed bytes (the on-disk layout).
    pub fn packed(&self) -> &[u8] {
        &self.bits
    }

    /// Whether voxel `v` is occupied. `v` must be inside the grid.
    pub fn get(&self, v: Voxel) -> bool {
        let i = self.spec.linear_index(v);
        (self.bits[i / 8] >> (i % 8)) & 1 == 1
    }

    /// Marks voxel `v` occupied or free. `v` must be inside the grid.
    pub fn set(&mut self, v: Voxel, occupied: bool) {
        let i = self.spec.linear_index(v);
        if occupied {
            self.bits[i / 8] |= 1 << (i % 8);
        } else {
            self.bits[i / 8] &= !(1 << (i % 8));
        }
    }

    /// Number of occupied voxels.
    pub fn count(&self) -> u64 {
        let (words, rest) = self.bits.as_chunks::<8>();
        let full: u64 = words.iter().map(|w| u64::from(u64::from_le_bytes(*w).count_ones())).sum();
        full + rest.iter().map(|b| u64::from(b.count_ones())).sum::<u64>()
    }

    /// Occupied-voxel intersection and union with `other` (same spec required).
    pub fn overlap(&self, other: &Self) -> Result<Overlap, OccupancyError> {
        if self.spec != other.spec {
            return Err(OccupancyError::SpecMismatch(Box::new(self.spec), Box::new(other.spec)));
        }
        let (a_words, a_rest) = self.bits.as_chunks::<8>();
        let (b_words, b_rest) = other.bits.as_chunks::<8>();
        let mut overlap = Overlap::default();
        for (a, b) in a_words.iter().zip(b_words) {
            let (a, b) = (u64::from_le_bytes(*a), u64::from_le_bytes(*b));
            overlap.intersection += u64::from((a & b).count_ones());
            overlap.union += u64::from((a | b).count_ones());
        }
        for (a, b) in a_rest.iter().zip(b_rest) {
            overlap.intersection += u64::from((a & b).count_ones());
            overlap.union += u64::from((a | b).count_ones());
        }
        Ok(overlap)
    }

    /// IoU of the occupied class with `other`; 1.0 when both are empty.
    pub fn iou(&self, other: &Self) -> Result<f64, OccupancyError> {
        Ok(self.overlap(other)?.iou())
    }

    /// The coarse top-down footprint: `[⌈X / pool⌉, ⌈Y / pool⌉]` cells, row-major, each true when
    /// any voxel of its `pool × pool` columns, at any height, is occupied.
    pub fn footprint(&self, pool: usize) -> Vec<bool> {
        let [nz, nx, ny] = self.spec.shape_zxy();
        let pool = pool.max(1);
        let fy = ny.div_ceil(pool);
        let mut cells = vec![false; nx.div_ceil(pool) * fy];
        for z in 0..nz {
            for x in 0..nx {
                for y in 0..ny {
                    if self.get(Voxel { x, y, z }) {
                        cells[(x / pool) * fy + y / pool] = true;
                    }
                }
            }
        }
        cells
    }

    /// Top-down picture: one pixel per (x, y) column scaled by `scale`, forward (+x) up and left
    /// (+y) left, occupied columns coloured by the height of their highest occupied voxel (dark
    /// blue low → yellow high), free columns white.
    pub fn top_down_image(&self, scale: u32) -> RgbImage {
        let [nz, nx, ny] = self.spec.shape_zxy();
        let scale = scale.max(1);
        let mut image = RgbImage::from_pixel(ny as u32 * scale, nx as u32 * scale, Rgb([255, 255, 255]));
        for x in 0..nx {
            for y in 0..ny {
                let top = (0..nz).rev().find(|&z| self.get(Voxel { x, y, z }));
                let Some(z) = top else { continue };
                let colour = height_colour(z as f64 / (nz.max(2) - 1) as f64);
                let (col, row) = ((ny - 1 - y) as u32 * scale, (nx - 1 - x) as u32 * scale);
                for dy in 0..scale {
                    for dx in 0..scale {
                        image.put_pixel(col + dx, row + dy, colour);
                    }
                }
            }
        }
        image
    }

    /// Writes [`OccupancyGrid::top_down_image`] as a PNG.
    pub fn save_top_down_png(&self, path: &Path, scale: u32) -> Result<(), image::ImageError> {
        self.top_down_image(scale).save_with_format(path, image::ImageFormat::Png)
    }
}

/// The eight 0.0 / 1.0 values of each packed byte, least significant bit first.
static BYTE_TO_DENSE: [[f32; 8]; 256] = {
    let mut table = [[0.0; 8]; 256];
    let mut byte = 0;
    while byte < 256 {
        let mut bit = 0;
        while bit < 8 {
            table[byte][bit] = ((byte >> bit) & 1) as f32;
            bit += 1;
        }
        byte += 1;
    }
    table
};

/// Colour for a height fraction `t` in [0, 1]: a blue → green → yellow ramp.
fn height_colour(t: f64) -> Rgb<u8> {
    const STOPS: [[f64; 3]; 3] = [[40.0, 40.0, 150.0], [30.0, 160.0, 100.0], [250.0, 220.0, 40.0]];
    let t = t.clamp(0.0, 1.0) * 2.0;
    let (a, b, f) = if t < 1.0 { (STOPS[0], STOPS[1], t) } else { (STOPS[1], STOPS[2], t - 1.0) };
    Rgb(std::array::from_fn(|c| (a[c] + (b[c] - a[c]) * f).round() as u8))
}
