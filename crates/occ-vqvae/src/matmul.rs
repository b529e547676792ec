//! One-thread `f32` matrix products on strided slices (gemm), for the project's CPU kernels.

/// `dst[m × n] (+)= lhs[m × k] · rhs[k × n]` on one thread; `dst` rows are `dst_row` apart and
/// columns adjacent; `lhs` and `rhs` are given as (row stride, column stride).
#[allow(clippy::too_many_arguments)]
pub fn matmul(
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
