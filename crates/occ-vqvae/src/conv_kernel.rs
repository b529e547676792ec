//! A CPU kernel for 2-D convolution in `f32`, forward and backward: im2col over a few output
//! rows at a time (so that the patch matrix stays in cache) and one matrix product per tile,
//! tiles in parallel in the forward pass and batch rows in the backward pass. `flex` derives a convolution's gradients as further convolutions (the
//! input gradient as a transposed convolution, the weight gradient as a convolution whose kernel
//! is the output gradient), which made the VQ-VAE step 2–3× slower than PyTorch's; here both
//! gradients are matrix products over the same tiles (`cargo bench -p occ-vqvae --bench conv` times
//! it against burn's `conv2d`, `python3 scripts/vqvae_reference.py conv-bench` PyTorch's).
//!
//! Layouts are burn's: `x [B, C_in, H, W]`, `weight [C_out, C_in, k, k]`, `bias [C_out]`, output
//! `[B, C_out, H_out, W_out]`, all contiguous, row-major.

use std::ops::Range;

use rayon::prelude::*;

/// The patch matrix of one tile holds at most this many bytes (it is rebuilt for each tile),
/// unless a single output row needs more: a tile holds at least one.
const TILE_BYTES: usize = 1024 * 1024;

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
    /// is smaller than the kernel or the stride is 0.
    pub fn output(&self) -> Option<[usize; 2]> {
        let side = |n: usize| {
            let padded = n + 2 * self.padding;
            (self.stride > 0 && padded >= self.kernel).then(|| (padded - self.kernel) / self.stride + 1)
        };
        Some([side(self.input[0])?, side(self.input[1])?])
    }

    fn output_dims(&self) -> [usize; 2] {
        self.output().expect("a convolution geometry with an output")
    }

    /// Rows of the patch matrix: `C_in · k²`.
    fn patch_len(&self) -> usize {
        self.channels_in * self.kernel * self.kernel
    }

    fn input_len(&self) -> usize {
        self.channels_in * self.input[0] * self.input[1]
    }

    fn output_len(&self) -> usize {
        let [h, w] = self.output_dims();
        self.channels_out * h * w
    }

    /// Output rows per tile.
    fn tile_rows(&self) -> usize {
        let [h, w] = self.output_dims();
        (TILE_BYTES / (self.patch_len() * w * size_of::<f32>())).clamp(1, h)
    }

    /// The tiles' output row ranges.
    fn tiles(&self) -> impl Iterator<Item = (usize, usize)> {
        let ([h, _], step) = (self.output_dims(), self.tile_rows());
        (0..h).step_by(step).map(move |start| (start, (start + step).min(h)))
    }

    /// The output columns whose kernel column `kx` falls inside the input, and the input column
    /// the first of them reads (consecutive ones read every `stride`-th).
    fn columns(&self, kx: usize) -> (Range<usize>, usize) {
        let ([_, wo], w, (s, p)) = (self.output_dims(), self.input[1], (self.stride, self.padding));
        let first = p.saturating_sub(kx).div_ceil(s).min(wo);
        let end = (w + p).saturating_sub(kx).div_ceil(s).min(wo);
        (first..end.max(first), (first * s + kx).saturating_sub(p))
    }

    /// The input row read by output row `oy` at kernel row `ky`, if inside the input.
    fn input_row(&self, oy: usize, ky: usize) -> Option<usize> {
        (oy * self.stride + ky).checked_sub(self.padding).filter(|&iy| iy < self.input[0])
    }

    /// Calls `visit(tile_row, source)` for every row of the patch matrix of output rows `rows`
    /// (`[C_in · k², rows · W_out]`, one `W_out`-long run per patch row and output row):
    /// `tile_row` is where the run starts in the tile, `source` the run's reads of one batch row
    /// of `x` (`None` when the run reads none, its kernel row or column lying in the padding): the
    /// output columns that read the input and the offset in `x` of the first one's input.
    fn for_each_run(
        &self,
        rows: (usize, usize),
        mut visit: impl FnMut(usize, Option<(Range<usize>, usize)>),
    ) {
        let ([_, wo], [h, w], k) = (self.output_dims(), self.input, self.kernel);
        let tile_len = (rows.1 - rows.0) * wo;
        for c in 0..self.channels_in {
            for ky in 0..k {
                for kx in 0..k {
                    let patch_row = (c * k + ky) * k + kx;
                    let (columns, first_input) = self.columns(kx);
                    for oy in rows.0..rows.1 {
                        let tile_row = patch_row * tile_len + (oy - rows.0) * wo;
                        let source = self
                            .input_row(oy, ky)
                            .filter(|_| !columns.is_empty())
                            .map(|iy| (columns.clone(), (c * h + iy) * w + first_input));
                        visit(tile_row, source);
                    }
                }
            }
        }
    }

    /// Fills `patches` (`[C_in · k², rows · W_out]`) from one batch row of `x`.
    fn im2col(&self, x: &[f32], rows: (usize, usize), patches: &mut [f32]) {
        let ([_, wo], s) = (self.output_dims(), self.stride);
        self.for_each_run(rows, |tile_row, source| {
            let run = &mut patches[tile_row..tile_row + wo];
            let Some((columns, from)) = source else { return run.fill(0.0) };
            run[..columns.start].fill(0.0);
            run[columns.end..].fill(0.0);
            let (run, n) = (&mut run[columns.clone()], columns.len());
            match s {
                1 => run.copy_from_slice(&x[from..from + n]),
                _ => run.iter_mut().zip(x[from..].iter().step_by(s)).for_each(|(d, v)| *d = *v),
            }
        });
    }

    /// Adds `patches` back onto the input positions they were read from (the adjoint of
    /// [`Self::im2col`]).
    fn col2im(&self, patches: &[f32], rows: (usize, usize), dx: &mut [f32]) {
        let ([_, wo], s) = (self.output_dims(), self.stride);
        self.for_each_run(rows, |tile_row, source| {
            let Some((columns, to)) = source else { return };
            let run = &patches[tile_row..tile_row + wo][columns];
            dx[to..].iter_mut().step_by(s).zip(run).for_each(|(d, v)| *d += v);
        });
    }

    fn check(&self, batch: usize, x: &[f32], weight: &[f32]) {
        assert!(
            self.channels_in > 0 && self.channels_out > 0 && self.input_len() > 0 && self.output().is_some(),
            "a convolution with channels, an input and an output: {self:?}"
        );
        assert_eq!(x.len(), batch * self.input_len(), "x is [B, C_in, H, W]");
        assert_eq!(weight.len(), self.channels_out * self.patch_len(), "weight is [C_out, C_in, k, k]");
    }
}

/// `dst[m × n] (+)= lhs[m × k] · rhs[k × n]` on one thread; `dst` rows are `dst_row` apart and
/// columns adjacent; `lhs` and `rhs` are given as (row stride, column stride).
#[allow(clippy::too_many_arguments)]
fn matmul(
    [m, n, k]: [usize; 3],
    dst: &mut [f32],
    dst_row: usize,
    accumulate: bool,
    lhs: &[f32],
    [lhs_row, lhs_col]: [usize; 2],
    rhs: &[f32],
    [rhs_row, rhs_col]: [usize; 2],
) {
    let last = |rows: usize, cols: usize, row: usize, col: usize| (rows - 1) * row + (cols - 1) * col;
    assert!(m > 0 && n > 0 && k > 0);
    assert!(last(m, n, dst_row, 1) < dst.len());
    assert!(last(m, k, lhs_row, lhs_col) < lhs.len() && last(k, n, rhs_row, rhs_col) < rhs.len());
    // SAFETY: the assertions above keep every element the strides address inside its slice, and
    // `dst` is borrowed mutably, so it aliases neither operand.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst.as_mut_ptr(),
            1,
            dst_row as isize,
            accumulate,
            lhs.as_ptr(),
            lhs_col as isize,
            lhs_row as isize,
            rhs.as_ptr(),
            rhs_col as isize,
            rhs_row as isize,
            if accumulate { 1.0 } else { 0.0 },
            1.0,
            false,
            false,
            false,
            gemm::Parallelism::None,
        )
    }
}

/// The convolution of `batch` rows: `out = conv(x, weight) + bias`. Tiles of every row run in
/// parallel, so that a single row (inference) uses every thread too.
pub fn forward(geometry: &ConvGeometry, batch: usize, x: &[f32], weight: &[f32], bias: &[f32]) -> Vec<f32> {
    geometry.check(batch, x, weight);
    assert_eq!(bias.len(), geometry.channels_out, "bias is [C_out]");
    let g = geometry;
    let ([ho, wo], patch_len, c_out) = (g.output_dims(), g.patch_len(), g.channels_out);
    let tiles: Vec<(usize, usize)> = g.tiles().collect();
    let work: Vec<(usize, (usize, usize))> =
        (0..batch).flat_map(|row| tiles.iter().map(move |&rows| (row, rows))).collect();
    // Each tile's output `[C_out, rows · W_out]`, in `work`'s order.
    let blocks: Vec<Vec<f32>> = work
        .par_iter()
        .map_init(
            || vec![0.0f32; patch_len * g.tile_rows() * wo],
            |patches, &(row, rows)| {
                let tile = (rows.1 - rows.0) * wo;
                g.im2col(&x[row * g.input_len()..][..g.input_len()], rows, &mut patches[..patch_len * tile]);
                let mut block = vec![0.0f32; c_out * tile];
                matmul(
                    [c_out, tile, patch_len],
                    &mut block,
                    tile,
                    false,
                    weight,
                    [patch_len, 1],
                    patches,
                    [tile, 1],
                );
                for (channel, run) in block.chunks_mut(tile).enumerate() {
                    run.iter_mut().for_each(|v| *v += bias[channel]);
                }
                block
            },
        )
        .collect();
    let mut out = vec![0.0f32; batch * g.output_len()];
    out.par_chunks_mut(g.output_len()).zip(blocks.par_chunks(tiles.len())).for_each(|(out, blocks)| {
        for (&rows, block) in tiles.iter().zip(blocks) {
            let tile = (rows.1 - rows.0) * wo;
            for (channel, run) in block.chunks(tile).enumerate() {
                out[channel * ho * wo + rows.0 * wo..][..tile].copy_from_slice(run);
            }
        }
    });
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
    let ([ho, wo], patch_len, c_out) = (g.output_dims(), g.patch_len(), g.channels_out);
    let mut dx = vec![0.0f32; if input_gradient { batch * g.input_len() } else { 0 }];
    let dx_rows: Vec<&mut [f32]> = match input_gradient {
        true => dx.chunks_mut(g.input_len()).collect(),
        false => (0..batch).map(|_| &mut [][..]).collect(),
    };
    // Each batch row's share of the weight and bias gradients, summed afterwards in row order,
    // so that the result does not depend on how the rows were spread over threads.
    let shares: Vec<(Vec<f32>, Vec<f32>)> = dx_rows
        .into_par_iter()
        .zip(x.par_chunks(g.input_len()))
        .zip(dy.par_chunks(g.output_len()))
        .map(|((dx, x), dy)| {
            let (mut dweight, mut dbias) = (vec![0.0f32; c_out * patch_len], vec![0.0f32; c_out]);
            let mut patches = vec![0.0f32; patch_len * g.tile_rows() * wo];
            for rows in g.tiles() {
                let tile = (rows.1 - rows.0) * wo;
                let dy_tile = &dy[rows.0 * wo..];
                g.im2col(x, rows, &mut patches[..patch_len * tile]);
                // dweight [C_out, C_in·k²] += dy [C_out, tile] · patchesᵀ [tile, C_in·k²]
                matmul(
                    [c_out, patch_len, tile],
                    &mut dweight,
                    patch_len,
                    true,
                    dy_tile,
                    [ho * wo, 1],
                    &patches,
                    [1, tile],
                );
                if !input_gradient {
                    continue;
                }
                // dpatches [C_in·k², tile] = weightᵀ [C_in·k², C_out] · dy [C_out, tile]
                matmul(
                    [patch_len, tile, c_out],
                    &mut patches,
                    tile,
                    false,
                    weight,
                    [1, patch_len],
                    dy_tile,
                    [ho * wo, 1],
                );
                g.col2im(&patches[..patch_len * tile], rows, dx);
            }
            for (channel, plane) in dy.chunks(ho * wo).enumerate() {
                dbias[channel] += plane.iter().sum::<f32>();
            }
            (dweight, dbias)
        })
        .collect();
    let (mut dweight, mut dbias) = (vec![0.0f32; c_out * patch_len], vec![0.0f32; c_out]);
    for (dw, db) in shares {
        dweight.iter_mut().zip(dw).for_each(|(a, b)| *a += b);
        dbias.iter_mut().zip(db).for_each(|(a, b)| *a += b);
    }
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
            // Enough output rows for several tiles.
            g(8, 3, [40, 30], 3, 1, 1),
        ]
    }

    #[test]
    fn the_forward_pass_is_the_convolution() {
        for g in geometries() {
            let batch = 3;
            let x = values(batch * g.input_len(), 1);
            let weight = values(g.channels_out * g.patch_len(), 2);
            let bias = values(g.channels_out, 3);
            let out = forward(&g, batch, &x, &weight, &bias);
            let expected = brute_force(&g, batch, &x, &weight, &bias);
            let err = out.iter().zip(&expected).map(|(a, b)| (*a as f64 - b).abs()).fold(0.0, f64::max);
            assert!(err < 1e-5, "{g:?}: max error {err}");
        }
    }

    #[test]
    fn the_gradients_match_finite_differences() {
        for g in geometries().into_iter().filter(|g| g.input[0] < 40) {
            let batch = 2;
            let x = values(batch * g.input_len(), 4);
            let weight = values(g.channels_out * g.patch_len(), 5);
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
        assert_eq!(ConvGeometry { padding: 2, ..g }.output(), Some([2, 2]));
    }
}
