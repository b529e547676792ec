//! Strided matrix transposes, the layout changes between burn's channel planes `[C, H, W]` and
//! the convolution kernel's channels-last rows `[W, C]`: eight-by-eight blocks in AVX registers
//! where the CPU has them (24 shuffles for 64 values, against a scalar load and store each), the
//! rest element by element.

/// A `rows × cols` matrix in a slice: element `(i, j)` at `i · stride + j`.
#[derive(Debug, Clone, Copy)]
pub struct Strided {
    pub rows: usize,
    pub cols: usize,
    pub stride: usize,
}

impl Strided {
    /// Whether every element lies inside a slice of `len` values (an end past `usize::MAX` does
    /// not).
    fn fits(&self, len: usize) -> bool {
        let end =
            (self.rows.saturating_sub(1)).checked_mul(self.stride).and_then(|n| n.checked_add(self.cols));
        self.rows == 0 || self.cols == 0 || end.is_some_and(|end| end <= len)
    }
}

/// `dst[j · dst_stride + i] = src[i · src.stride + j] (+ add[j])` for every element `(i, j)` of
/// `src`, `add` one value per column of `src` (per row of the result).
///
/// # Panics
/// When an element of either matrix lies outside its slice, the result's rows overlap
/// (`dst_stride < src.rows`), or `add` is shorter than a row of `src`.
pub fn transpose(src: &[f32], shape: Strided, dst: &mut [f32], dst_stride: usize, add: Option<&[f32]>) {
    let target = Strided { rows: shape.cols, cols: shape.rows, stride: dst_stride };
    assert!(shape.fits(src.len()) && target.fits(dst.len()), "{shape:?} → {target:?} outside the slices");
    assert!(add.is_none_or(|add| add.len() >= shape.cols), "one value to add per column");
    assert!(
        shape.cols <= 1 || dst_stride >= shape.rows,
        "the result's rows overlap: {shape:?} → {dst_stride}"
    );
    let (blocks_i, blocks_j) = (shape.rows / 8 * 8, shape.cols / 8 * 8);
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx") {
        for i in (0..blocks_i).step_by(8) {
            for j in (0..blocks_j).step_by(8) {
                let add = add.map(|add| &add[j..j + 8]);
                // SAFETY: AVX is present; the block's rows `i..i + 8` and columns `j..j + 8` lie
                // inside both matrices, which the assertion above keeps inside their slices.
                unsafe {
                    avx::block(
                        src.as_ptr().add(i * shape.stride + j),
                        shape.stride,
                        dst.as_mut_ptr().add(j * dst_stride + i),
                        dst_stride,
                        add,
                    )
                }
            }
        }
        scalar(src, shape, dst, dst_stride, add, [blocks_i, blocks_j]);
        return;
    }
    scalar(src, shape, dst, dst_stride, add, [0, 0]);
}

/// The elements outside the first `blocks[0]` rows' first `blocks[1]` columns.
fn scalar(
    src: &[f32],
    shape: Strided,
    dst: &mut [f32],
    dst_stride: usize,
    add: Option<&[f32]>,
    blocks: [usize; 2],
) {
    for i in 0..shape.rows {
        let from = if i < blocks[0] { blocks[1] } else { 0 };
        for j in from..shape.cols {
            dst[j * dst_stride + i] = src[i * shape.stride + j] + add.map_or(0.0, |add| add[j]);
        }
    }
}

#[cfg(target_arch = "x86_64")]
mod avx {
    use std::arch::x86_64::*;

    /// One 8 × 8 block: rows `src + r · src_stride`, columns `dst + c · dst_stride`.
    ///
    /// # Safety
    /// AVX is present, and the 8 rows of 8 values at `src` and at `dst` are inside their
    /// allocations.
    #[target_feature(enable = "avx")]
    pub unsafe fn block(
        src: *const f32,
        src_stride: usize,
        dst: *mut f32,
        dst_stride: usize,
        add: Option<&[f32]>,
    ) {
        // SAFETY: the caller's contract covers every load and store.
        unsafe {
            let r: [__m256; 8] = std::array::from_fn(|k| _mm256_loadu_ps(src.add(k * src_stride)));
            let t = [
                _mm256_unpacklo_ps(r[0], r[1]),
                _mm256_unpackhi_ps(r[0], r[1]),
                _mm256_unpacklo_ps(r[2], r[3]),
                _mm256_unpackhi_ps(r[2], r[3]),
                _mm256_unpacklo_ps(r[4], r[5]),
                _mm256_unpackhi_ps(r[4], r[5]),
                _mm256_unpacklo_ps(r[6], r[7]),
                _mm256_unpackhi_ps(r[6], r[7]),
            ];
            let s = [
                _mm256_shuffle_ps::<0x44>(t[0], t[2]),
                _mm256_shuffle_ps::<0xEE>(t[0], t[2]),
                _mm256_shuffle_ps::<0x44>(t[1], t[3]),
                _mm256_shuffle_ps::<0xEE>(t[1], t[3]),
                _mm256_shuffle_ps::<0x44>(t[4], t[6]),
                _mm256_shuffle_ps::<0xEE>(t[4], t[6]),
                _mm256_shuffle_ps::<0x44>(t[5], t[7]),
                _mm256_shuffle_ps::<0xEE>(t[5], t[7]),
            ];
            let columns = [
                _mm256_permute2f128_ps::<0x20>(s[0], s[4]),
                _mm256_permute2f128_ps::<0x20>(s[1], s[5]),
                _mm256_permute2f128_ps::<0x20>(s[2], s[6]),
                _mm256_permute2f128_ps::<0x20>(s[3], s[7]),
                _mm256_permute2f128_ps::<0x31>(s[0], s[4]),
                _mm256_permute2f128_ps::<0x31>(s[1], s[5]),
                _mm256_permute2f128_ps::<0x31>(s[2], s[6]),
                _mm256_permute2f128_ps::<0x31>(s[3], s[7]),
            ];
            for (k, column) in columns.into_iter().enumerate() {
                let column = match add {
                    Some(add) => _mm256_add_ps(column, _mm256_set1_ps(add[k])),
                    None => column,
                };
                _mm256_storeu_ps(dst.add(k * dst_stride), column);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    type Transpose = fn(&[f32], Strided, &mut [f32], usize, Option<&[f32]>);

    /// What a CPU without AVX runs: every element by the scalar path.
    fn scalar_only(src: &[f32], shape: Strided, dst: &mut [f32], dst_stride: usize, add: Option<&[f32]>) {
        scalar(src, shape, dst, dst_stride, add, [0, 0])
    }

    #[test]
    fn every_element_lands_at_its_transposed_place() {
        // Shapes with and without full blocks, strides wider than the rows.
        for (rows, cols, src_stride, dst_stride) in
            [(8, 8, 8, 8), (19, 13, 21, 20), (5, 17, 17, 9), (16, 3, 4, 18)]
        {
            let shape = Strided { rows, cols, stride: src_stride };
            let src: Vec<f32> = (0..(rows - 1) * src_stride + cols).map(|v| v as f32).collect();
            let add: Vec<f32> = (0..cols).map(|j| 1000.0 * j as f32).collect();
            // The dispatching function (AVX blocks where the CPU has them) and the scalar path
            // alone.
            let ways: [(&str, Transpose); 2] = [("dispatched", transpose), ("scalar", scalar_only)];
            for ((way, run), add) in ways.into_iter().flat_map(|way| [(way, None), (way, Some(&add[..]))]) {
                let mut dst = vec![-1.0; (cols - 1) * dst_stride + rows];
                run(&src, shape, &mut dst, dst_stride, add);
                for (index, &value) in dst.iter().enumerate() {
                    let (j, i) = (index / dst_stride, index % dst_stride);
                    let expected = match i < rows {
                        true => src[i * src_stride + j] + add.map_or(0.0, |add| add[j]),
                        false => -1.0,
                    };
                    assert_eq!(
                        value, expected,
                        "{way}: {rows}×{cols} ({src_stride}, {dst_stride}) at ({i}, {j})"
                    );
                }
            }
        }
    }

    #[test]
    #[should_panic(expected = "outside the slices")]
    fn a_matrix_past_its_slice_is_refused() {
        transpose(&[0.0; 10], Strided { rows: 3, cols: 4, stride: 4 }, &mut [0.0; 12], 3, None);
    }

    #[test]
    #[should_panic(expected = "outside the slices")]
    fn a_stride_whose_end_overflows_is_refused() {
        transpose(&[0.0; 8], Strided { rows: 9, cols: 8, stride: 1 << 63 }, &mut [0.0; 72], 9, None);
    }

    #[test]
    #[should_panic(expected = "overlap")]
    fn overlapping_result_rows_are_refused() {
        transpose(&[0.0; 12], Strided { rows: 3, cols: 4, stride: 4 }, &mut [0.0; 12], 2, None);
    }
}
