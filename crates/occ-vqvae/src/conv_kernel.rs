//! A CPU kernel for 2-D convolution in `f32`, forward and backward, as matrix products that read
//! the input where it lies (an implicit GEMM). Each batch row is laid out once channels-last on
//! its zero-padded grid `[H + 2p, W + 2p, C_in]`: there the `k · C_in` values that one kernel row
//! reads at an output position are contiguous, and the next output position's start lies
//! `s · C_in` further on, so each kernel row is one matrix product over all the output positions
//! of a tile, and no patch matrix is built (the im2col kernel this replaced copied every input
//! value `k²` times and ran its products at two thirds of this layout's speed). The output is
//! computed over the grid's full width, `W + 2p` positions per output row of which `W_out` are
//! kept: the rest read padding and the next rows and are dropped, which costs `(W + 2p) / W_out − 1`
//! more work, 2.5 % at stride 1 on 80 columns and about twice the work at stride 2.
//!
//! The input gradient is the same product over the output gradient spread on a grid (every
//! `s`-th cell, the rest zero) with the kernel flipped; the weight gradient is one product per
//! kernel row of the output gradient with the input's grid. Tiles of output rows run in parallel
//! in the forward pass, batch rows in the backward pass (`cargo bench --bench conv` times it
//! against burn's `conv2d`, `python3 scripts/vqvae_reference.py conv-bench` PyTorch's).
//!
//! Layouts are burn's: `x [B, C_in, H, W]`, `weight [C_out, C_in, k, k]`, `bias [C_out]`, output
//! `[B, C_out, H_out, W_out]`, all contiguous, row-major.

use std::ops::Range;

use rayon::prelude::*;

use crate::matmul::matmul;

use crate::scratch::Scratch;
use crate::transpose::{Strided, transpose};

/// A forward tile's output rows read at most about this many bytes of the input grid (at least
/// one row).
const TILE_BYTES: usize = 256 * 1024;

/// The shape of one convolution: square kernel `k`, stride `s` and zero padding `p` on every side.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ConvGeometry {
    pub channels_in: usize,
    pub channels_out: usize,
    /// `[H, W]` of the input.
    pub input: [usize; 2],
    pub kernel: usize,
    pub stride: usize,
    pub padding: usize,
}

impl ConvGeometry {
    /// `[H_out, W_out] = [(H + 2p − k) / s + 1, (W + 2p − k) / s + 1]`; `None` when the padded input
    /// is smaller than the kernel, or the kernel or the stride is 0.
    pub fn output(&self) -> Option<[usize; 2]> {
        let side = |n: usize| {
            let padded = n + 2 * self.padding;
            (self.stride > 0 && self.kernel > 0 && padded >= self.kernel)
                .then(|| (padded - self.kernel) / self.stride + 1)
        };
        Some([side(self.input[0])?, side(self.input[1])?])
    }

    fn output_dims(&self) -> [usize; 2] {
        self.output().expect("a convolution geometry with an output")
    }

    fn weight_len(&self) -> usize {
        self.channels_out * self.channels_in * self.kernel * self.kernel
    }

    fn input_len(&self) -> usize {
        self.channels_in * self.input[0] * self.input[1]
    }

    fn output_len(&self) -> usize {
        let [h, w] = self.output_dims();
        self.channels_out * h * w
    }

    /// The forward pass: the input on its padded grid `[H + 2p, W + 2p]`.
    fn forward_product(&self) -> Product {
        let ([h, w], p) = (self.input, self.padding);
        Product {
            grid: [h + 2 * p, w + 2 * p],
            channels: self.channels_in,
            kernel: self.kernel,
            stride: self.stride,
            outputs: self.channels_out,
            out_rows: self.output_dims()[0],
        }
    }

    /// The input gradient: the output gradient spread on a grid `[H + k − 1, W + k − 1]`,
    /// correlated with the flipped kernel at stride 1.
    fn input_gradient_product(&self) -> Product {
        let ([h, w], k) = (self.input, self.kernel);
        Product {
            grid: [h + k - 1, w + k - 1],
            channels: self.channels_out,
            kernel: k,
            stride: 1,
            outputs: self.channels_in,
            out_rows: h,
        }
    }

    /// Index of `[o, i, y, x]` (output channel, input channel, kernel row, kernel column) in
    /// burn's `[C_out, C_in, k, k]`.
    fn burn_index(&self, [o, i, y, x]: [usize; 4]) -> usize {
        ((o * self.channels_in + i) * self.kernel + y) * self.kernel + x
    }

    /// The same in the forward product's `[C_out, k, k, C_in]`.
    fn forward_index(&self, [o, i, y, x]: [usize; 4]) -> usize {
        ((o * self.kernel + y) * self.kernel + x) * self.channels_in + i
    }

    /// The same in the input gradient's `[C_in, k, k, C_out]`, the kernel flipped.
    fn flipped_index(&self, [o, i, y, x]: [usize; 4]) -> usize {
        let k = self.kernel;
        ((i * k + (k - 1 - y)) * k + (k - 1 - x)) * self.channels_out + o
    }

    /// A kernel copied between layouts: `dst[to(j)] = src[from(j)]` for every index `j`.
    fn relayout(
        &self,
        src: &[f32],
        from: impl Fn(&Self, [usize; 4]) -> usize,
        to: impl Fn(&Self, [usize; 4]) -> usize,
    ) -> Vec<f32> {
        let mut dst = vec![0.0f32; self.weight_len()];
        for o in 0..self.channels_out {
            for i in 0..self.channels_in {
                for y in 0..self.kernel {
                    for x in 0..self.kernel {
                        dst[to(self, [o, i, y, x])] = src[from(self, [o, i, y, x])];
                    }
                }
            }
        }
        dst
    }

    fn check(&self, batch: usize, x: &[f32], weight: &[f32]) {
        assert!(
            self.channels_in > 0 && self.channels_out > 0 && self.input_len() > 0 && self.output().is_some(),
            "a convolution with channels, an input and an output: {self:?}"
        );
        assert_eq!(x.len(), batch * self.input_len(), "x is [B, C_in, H, W]");
        assert_eq!(weight.len(), self.weight_len(), "weight is [C_out, C_in, k, k]");
    }
}

/// A correlation of a `k × k` kernel with `channels` channels over a channels-last grid
/// `[rows, cols, channels]` at stride `s`, as matrix products: `outputs` values at each of the
/// `out_rows · cols` output positions (output row `r`, column `c` reads the grid from
/// `(s · r, s · c)`; the columns past the valid output width are dropped by the caller).
struct Product {
    /// `[rows, cols]`.
    grid: [usize; 2],
    channels: usize,
    kernel: usize,
    stride: usize,
    outputs: usize,
    out_rows: usize,
}

impl Product {
    /// Output positions: `out_rows · cols`.
    fn positions(&self) -> usize {
        self.out_rows * self.grid[1]
    }

    /// Length of a grid buffer: the grid and the zeros past it that the last positions read.
    fn grid_len(&self) -> usize {
        let ([rows, cols], k, s) = (self.grid, self.kernel, self.stride);
        let reach = s * (self.positions() - 1) + (k - 1) * cols + k;
        reach.max(rows * cols) * self.channels
    }

    /// `planes [channels, h, w]` on a zero grid, channels-last: value `(y, x)` at grid cell
    /// `(offset + step · y, offset + step · x)`; values falling outside the grid are dropped.
    fn scatter(&self, planes: &[f32], [h, w]: [usize; 2], step: usize, offset: isize) -> Scratch {
        let ([rows, cols], c) = (self.grid, self.channels);
        let (xs, ys) = (placed(offset, step, w, cols), placed(offset, step, h, rows));
        let first_cell = (offset + (step * xs.start) as isize) as usize * c;
        // The cells a row's values fill: from `first_cell`, every `step`-th cell.
        let filled = first_cell..first_cell + ((xs.len().max(1) - 1) * step + 1) * c;
        // The input row whose values grid row `r` holds, if any.
        let source = |r: usize| {
            let d = r as isize - offset;
            (d >= 0 && d % step as isize == 0 && !xs.is_empty())
                .then_some(d as usize / step)
                .filter(|y| ys.contains(y))
        };
        // Row by row, zeroed where no value lands and filled while it is in cache: the row's
        // `[channels, xs]` values transposed onto every `step`-th cell.
        let shape = Strided { rows: c, cols: xs.len(), stride: h * w };
        let mut grid = Scratch::stale(self.grid_len());
        for (r, row) in grid[..rows * cols * c].chunks_mut(cols * c).enumerate() {
            let Some(y) = source(r) else {
                row.fill(0.0);
                continue;
            };
            match step {
                1 => {
                    row[..filled.start].fill(0.0);
                    row[filled.end..].fill(0.0);
                }
                _ => row.fill(0.0),
            }
            transpose(&planes[y * w + xs.start..], shape, &mut row[first_cell..], step * c, None);
        }
        grid[rows * cols * c..].fill(0.0);
        grid
    }

    /// `dst [rows' positions, outputs] = Σ_ky grid's kernel row ky · weight_ky` for output rows
    /// `rows`: `weight [outputs, k, k, channels]`, `dst` row-major.
    fn forward(&self, grid: &[f32], weight: &[f32], rows: Range<usize>, dst: &mut [f32]) {
        let ([_, cols], c, s) = (self.grid, self.channels, self.stride);
        let (first, count, run) = (rows.start * cols, rows.len() * cols, self.kernel * c);
        for ky in 0..self.kernel {
            matmul(
                [count, self.outputs, run],
                dst,
                self.outputs,
                ky > 0,
                &grid[(s * first + ky * cols) * c..],
                [s * c, 1],
                &weight[ky * run..],
                [1, self.kernel * run],
            );
        }
    }

    /// `dweight [outputs, k, k, channels]` (overwritten) `= Σ_positions dy [outputs, positions] ·
    /// grid`, `dy` zero at the dropped positions.
    fn weight_gradient(&self, grid: &[f32], dy: &[f32], dweight: &mut [f32]) {
        let ([_, cols], c, s, n) = (self.grid, self.channels, self.stride, self.positions());
        let run = self.kernel * c;
        for ky in 0..self.kernel {
            matmul(
                [self.outputs, run, n],
                &mut dweight[ky * run..],
                self.kernel * run,
                false,
                dy,
                [n, 1],
                &grid[ky * cols * c..],
                [s * c, 1],
            );
        }
    }

    /// Output rows per forward tile.
    fn tile_rows(&self) -> usize {
        let row_bytes = self.stride * self.grid[1] * self.channels * size_of::<f32>();
        (TILE_BYTES / row_bytes).clamp(1, self.out_rows)
    }
}

/// The `i < n` whose cell `offset + step · i` lies in `0..len`.
fn placed(offset: isize, step: usize, n: usize, len: usize) -> Range<usize> {
    let (step, len) = (step as isize, len as isize);
    let first = if offset < 0 { (-offset + step - 1) / step } else { 0 };
    let end = if len > offset { (len - offset + step - 1) / step } else { 0 };
    let (first, end) = (first as usize, (end as usize).min(n));
    first..end.max(first)
}

/// A product's output `[positions, channels]` (`cols` positions per row) as planes
/// `[channels, h, w]` (plus `bias` per channel), keeping each row's first `w` positions.
fn planes(
    wide: &[f32],
    [h, w]: [usize; 2],
    [cols, channels]: [usize; 2],
    bias: Option<&[f32]>,
    out: &mut [f32],
) {
    let shape = Strided { rows: w, cols: channels, stride: channels };
    for y in 0..h {
        transpose(&wide[y * cols * channels..], shape, &mut out[y * w..], h * w, bias);
    }
}

/// The convolution of `batch` rows: `out = conv(x, weight) + bias`. Tiles of every row run in
/// parallel, so that a single row (inference) uses every thread too.
pub fn forward(geometry: &ConvGeometry, batch: usize, x: &[f32], weight: &[f32], bias: &[f32]) -> Vec<f32> {
    geometry.check(batch, x, weight);
    assert_eq!(bias.len(), geometry.channels_out, "bias is [C_out]");
    let (g, product) = (geometry, geometry.forward_product());
    let ([ho, wo], cols, c_out) = (g.output_dims(), product.grid[1], g.channels_out);
    let weight = g.relayout(weight, ConvGeometry::burn_index, ConvGeometry::forward_index);
    let grids: Vec<Scratch> =
        x.par_chunks(g.input_len()).map(|x| product.scatter(x, g.input, 1, g.padding as isize)).collect();
    let (row_len, tile_rows) = (product.positions() * c_out, product.tile_rows());
    let mut wide = Scratch::stale(batch * row_len);
    wide.par_chunks_mut(row_len)
        .zip(grids.par_iter())
        .flat_map(|(row, grid)| {
            row.par_chunks_mut(tile_rows * cols * c_out).enumerate().map(move |t| (grid, t))
        })
        .for_each(|(grid, (tile, dst))| {
            let first = tile * tile_rows;
            product.forward(grid, &weight, first..(first + tile_rows).min(ho), dst)
        });
    // The grids were laid out on rayon's threads; they go back to those threads' pools, where the
    // next convolution's grids are laid out.
    grids.into_par_iter().for_each(drop);
    let mut out = vec![0.0f32; batch * g.output_len()];
    out.par_chunks_mut(g.output_len())
        .zip(wide.par_chunks(row_len))
        .for_each(|(out, wide)| planes(wide, [ho, wo], [cols, c_out], Some(bias), out));
    out
}

/// The gradients of a convolution given the gradient `dy` of its output: `(dx, dweight, dbias)`,
/// `dx` only when `input_gradient` (an input that is data needs none).
pub fn backward(
    geometry: &ConvGeometry,
    batch: usize,
    x: &[f32],
    weight: &[f32],
    dy: &[f32],
    input_gradient: bool,
) -> (Option<Vec<f32>>, Vec<f32>, Vec<f32>) {
    geometry.check(batch, x, weight);
    let g = geometry;
    assert_eq!(dy.len(), batch * g.output_len(), "dy is [B, C_out, H_out, W_out]");
    let ([ho, wo], c_out, (k, p)) = (g.output_dims(), g.channels_out, (g.kernel, g.padding));
    let (product, transposed) = (g.forward_product(), g.input_gradient_product());
    let flipped = g.relayout(weight, ConvGeometry::burn_index, ConvGeometry::flipped_index);
    let mut dx = vec![0.0f32; if input_gradient { batch * g.input_len() } else { 0 }];
    let dx_rows: Vec<&mut [f32]> = match input_gradient {
        true => dx.chunks_mut(g.input_len()).collect(),
        false => (0..batch).map(|_| &mut [][..]).collect(),
    };
    // Each batch row's input gradient and share of the weight and bias gradients; the shares are
    // summed afterwards in row order, so that the result does not depend on the threads.
    let shares: Vec<(Vec<f32>, Vec<f32>)> = dx_rows
        .into_par_iter()
        .zip(x.par_chunks(g.input_len()))
        .zip(dy.par_chunks(g.output_len()))
        .map(|((dx, x), dy)| {
            let grid = product.scatter(x, g.input, 1, p as isize);
            let cols = product.grid[1];
            let mut dy_wide = Scratch::stale(c_out * product.positions());
            for (wide, line) in dy_wide.chunks_mut(cols).zip(dy.chunks(wo)) {
                wide[..wo].copy_from_slice(line);
                wide[wo..].fill(0.0);
            }
            let mut dweight = vec![0.0f32; g.weight_len()];
            product.weight_gradient(&grid, &dy_wide, &mut dweight);
            let dbias = dy.chunks(ho * wo).map(|plane| plane.iter().sum()).collect();
            if input_gradient {
                let spread = transposed.scatter(dy, [ho, wo], g.stride, k as isize - 1 - p as isize);
                let mut dx_wide = Scratch::stale(transposed.positions() * g.channels_in);
                transposed.forward(&spread, &flipped, 0..g.input[0], &mut dx_wide);
                planes(&dx_wide, g.input, [transposed.grid[1], g.channels_in], None, dx);
            }
            (dweight, dbias)
        })
        .collect();
    let (mut dweight, mut dbias) = (vec![0.0f32; g.weight_len()], vec![0.0f32; c_out]);
    for (dw, db) in shares {
        dweight.iter_mut().zip(dw).for_each(|(a, b)| *a += b);
        dbias.iter_mut().zip(db).for_each(|(a, b)| *a += b);
    }
    let dweight = g.relayout(&dweight, ConvGeometry::forward_index, ConvGeometry::burn_index);
    (input_gradient.then_some(dx), dweight, dbias)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The convolution by its definition, in f64.
    fn brute_force(g: &ConvGeometry, batch: usize, x: &[f32], weight: &[f32], bias: &[f32]) -> Vec<f64> {
        let ([ho, wo], [h, w], k) = (g.output().unwrap(), g.input, g.kernel);
        let mut out = vec![0.0; batch * g.channels_out * ho * wo];
        for b in 0..batch {
            for o in 0..g.channels_out {
                for oy in 0..ho {
                    for ox in 0..wo {
                        let mut sum = bias[o] as f64;
                        for c in 0..g.channels_in {
                            for ky in 0..k {
                                for kx in 0..k {
                                    let iy = (oy * g.stride + ky) as isize - g.padding as isize;
                                    let ix = (ox * g.stride + kx) as isize - g.padding as isize;
                                    if (0..h as isize).contains(&iy) && (0..w as isize).contains(&ix) {
                                        let xi =
                                            ((b * g.channels_in + c) * h + iy as usize) * w + ix as usize;
                                        let wi = ((o * g.channels_in + c) * k + ky) * k + kx;
                                        sum += x[xi] as f64 * weight[wi] as f64;
                                    }
                                }
                            }
                        }
                        out[((b * g.channels_out + o) * ho + oy) * wo + ox] = sum;
                    }
                }
            }
        }
        out
    }

    fn values(n: usize, seed: usize) -> Vec<f32> {
        (0..n).map(|i| (((i * 37 + seed * 11) % 23) as f32 - 11.0) / 13.0).collect()
    }

    /// Leaves NaN in every thread's scratch buffers, so that a value the kernel reads before
    /// writing it makes the result NaN.
    fn poison_scratch() {
        let poison = || {
            let buffers: Vec<Scratch> = (0..4)
                .map(|i| {
                    let mut buffer = Scratch::stale(1 << (10 + 2 * i));
                    buffer.fill(f32::NAN);
                    buffer
                })
                .collect();
            drop(buffers);
        };
        rayon::broadcast(|_| poison());
        poison();
    }

    fn geometries() -> Vec<ConvGeometry> {
        let g = |channels_in, channels_out, input, kernel, stride, padding| ConvGeometry {
            channels_in,
            channels_out,
            input,
            kernel,
            stride,
            padding,
        };
        vec![
            g(3, 4, [7, 6], 3, 1, 1),
            g(3, 4, [7, 6], 3, 2, 1),
            g(2, 5, [5, 8], 3, 1, 0),
            g(2, 3, [6, 6], 1, 1, 0),
            g(4, 2, [9, 4], 5, 2, 2),
            // Kernel columns that read no input column at all.
            g(2, 2, [4, 1], 7, 1, 3),
            // A stride longer than the kernel, and strided without padding.
            g(2, 3, [7, 9], 1, 2, 0),
            g(3, 2, [8, 7], 3, 2, 0),
            // Padding wider than the kernel: output rows that read only padding.
            g(2, 3, [3, 4], 3, 2, 3),
            // Enough input bytes per output row for several forward tiles.
            g(64, 2, [24, 128], 3, 1, 1),
        ]
    }

    #[test]
    fn the_forward_pass_is_the_convolution() {
        for g in geometries() {
            poison_scratch();
            let batch = 3;
            let x = values(batch * g.input_len(), 1);
            let weight = values(g.weight_len(), 2);
            let bias = values(g.channels_out, 3);
            let out = forward(&g, batch, &x, &weight, &bias);
            let expected = brute_force(&g, batch, &x, &weight, &bias);
            let err = out.iter().zip(&expected).map(|(a, b)| (*a as f64 - b).abs()).fold(0.0, f64::max);
            assert!(err < 1e-5, "{g:?}: max error {err}");
        }
    }

    #[test]
    fn the_gradients_match_finite_differences() {
        for g in geometries().into_iter().filter(|g| g.input_len() < 2000) {
            poison_scratch();
            let batch = 2;
            let x = values(batch * g.input_len(), 4);
            let weight = values(g.weight_len(), 5);
            let bias = values(g.channels_out, 6);
            // The loss Σ r · conv(x): its gradient with respect to the output is r.
            let r: Vec<f32> = values(batch * g.output_len(), 7);
            let loss = |x: &[f32], weight: &[f32], bias: &[f32]| -> f64 {
                brute_force(&g, batch, x, weight, bias).iter().zip(&r).map(|(y, r)| y * *r as f64).sum()
            };
            let (dx, dweight, dbias) = backward(&g, batch, &x, &weight, &r, true);
            let (none, dweight_alone, dbias_alone) = backward(&g, batch, &x, &weight, &r, false);
            assert_eq!((none, &dweight_alone, &dbias_alone), (None, &dweight, &dbias));
            let dx = dx.unwrap();
            let h = 1e-2f32;
            let numeric = |i: usize, which: usize| {
                let mut plus = [x.clone(), weight.clone(), bias.clone()];
                let mut minus = plus.clone();
                plus[which][i] += h;
                minus[which][i] -= h;
                (loss(&plus[0], &plus[1], &plus[2]) - loss(&minus[0], &minus[1], &minus[2]))
                    / (2.0 * h as f64)
            };
            for (which, analytic) in [(0, &dx), (1, &dweight), (2, &dbias)] {
                for (i, a) in analytic.iter().enumerate() {
                    let n = numeric(i, which);
                    assert!(
                        (*a as f64 - n).abs() < 1e-3 * (1.0 + n.abs()),
                        "{g:?} input {which} [{i}]: {a} vs {n}"
                    );
                }
            }
        }
    }

    #[test]
    fn a_kernel_larger_than_the_padded_input_has_no_output() {
        let g =
            ConvGeometry { channels_in: 1, channels_out: 1, input: [2, 2], kernel: 5, stride: 1, padding: 1 };
        assert_eq!(g.output(), None);
        assert_eq!(ConvGeometry { stride: 0, ..g }.output(), None);
        assert_eq!(ConvGeometry { kernel: 0, ..g }.output(), None);
        assert_eq!(ConvGeometry { padding: 2, ..g }.output(), Some([2, 2]));
    }
}
