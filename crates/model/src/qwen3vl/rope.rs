//! Rotary position tables, computed on the host and uploaded once per forward.
//!
//! Text: multimodal RoPE. Positions on three axes (t, h, w) give three frequency tables; the
//! interleaved layout (Qwen3-VL) takes frequency `i` from the h table when `i ≡ 1 (mod 3)` and
//! `i < 3·section_h`, from the w table when `i ≡ 2 (mod 3)` and `i < 3·section_w`, else from t
//! (`THWTHW…TT`); the contiguous layout (Qwen2-VL) gives the first `section_t` frequencies to t,
//! the next `section_h` to h, the rest to w. Then `emb = cat(f, f)`.
//!
//! Vision: axial 2D RoPE over `head_dim / 4` frequencies: `[row·inv_freq, col·inv_freq]`, then
//! `cat(θ, θ)`.

use burn::prelude::*;

/// `1 / θ^(2i / dim)` for `i < dim / 2`, in f32 as transformers computes it.
pub fn inv_freq(theta: f64, dim: usize) -> Vec<f32> {
    (0..dim / 2).map(|i| 1.0 / (theta as f32).powf((2 * i) as f32 / dim as f32)).collect()
}

/// Which axis (0 = t, 1 = h, 2 = w) frequency `i` of `head_dim / 2` follows.
pub fn mrope_axis(i: usize, section: [usize; 3], interleaved: bool) -> usize {
    if interleaved {
        match i % 3 {
            1 if i < 3 * section[1] => 1,
            2 if i < 3 * section[2] => 2,
            _ => 0,
        }
    } else if i < section[0] {
        0
    } else if i < section[0] + section[1] {
        1
    } else {
        2
    }
}

/// Appends `cos` and `sin` of `cat(angles, angles)`.
fn push_doubled(angles: &[f32], cos: &mut Vec<f32>, sin: &mut Vec<f32>) {
    for _ in 0..2 {
        cos.extend(angles.iter().map(|a| a.cos()));
        sin.extend(angles.iter().map(|a| a.sin()));
    }
}

/// Text `(cos, sin)` `[B, 1, S, head_dim]` for positions `[3][B][S]`.
pub fn text_cos_sin(
    positions: &[Vec<Vec<i64>>; 3],
    theta: f64,
    head_dim: usize,
    section: [usize; 3],
    interleaved: bool,
    device: &Device,
) -> (Tensor<4>, Tensor<4>) {
    let inv = inv_freq(theta, head_dim);
    let axes: Vec<usize> = (0..head_dim / 2).map(|i| mrope_axis(i, section, interleaved)).collect();
    let (b, s) = (positions[0].len(), positions[0].first().map_or(0, Vec::len));
    let mut cos = Vec::with_capacity(b * s * head_dim);
    let mut sin = Vec::with_capacity(b * s * head_dim);
    for (row, column) in (0..b).flat_map(|row| (0..s).map(move |column| (row, column))) {
        let angles: Vec<f32> =
            inv.iter().zip(&axes).map(|(f, &axis)| positions[axis][row][column] as f32 * f).collect();
        push_doubled(&angles, &mut cos, &mut sin);
    }
    let shape = [b, 1, s, head_dim];
    (
        Tensor::from_data(TensorData::new(cos, shape), device),
        Tensor::from_data(TensorData::new(sin, shape), device),
    )
}

/// Vision `(cos, sin)` `[S, 1, head_dim]` for patch `(row, col)` positions.
pub fn vision_cos_sin(
    rows_cols: &[(usize, usize)],
    theta: f64,
    head_dim: usize,
    device: &Device,
) -> (Tensor<3>, Tensor<3>) {
    let inv = inv_freq(theta, head_dim / 2);
    let mut cos = Vec::with_capacity(rows_cols.len() * head_dim);
    let mut sin = Vec::with_capacity(rows_cols.len() * head_dim);
    for &(row, col) in rows_cols {
        let angles: Vec<f32> =
            inv.iter().map(|f| row as f32 * f).chain(inv.iter().map(|f| col as f32 * f)).collect();
        push_doubled(&angles, &mut cos, &mut sin);
    }
    let shape = [rows_cols.len(), 1, head_dim];
    (
        Tensor::from_data(TensorData::new(cos, shape), device),
        Tensor::from_data(TensorData::new(sin, shape), device),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn interleaved_layout_of_the_2b_model() {
        // Spec: THW repeated 20 times, then TTTT (T 24, H 20, W 20).
        let axes: Vec<usize> = (0..64).map(|i| mrope_axis(i, [24, 20, 20], true)).collect();
        for (i, &a) in axes.iter().enumerate() {
            let want = if i < 60 { i % 3 } else { 0 };
            assert_eq!(a, want, "frequency {i}");
        }
        assert_eq!(axes.iter().filter(|&&a| a == 0).count(), 24);
        let contiguous: Vec<usize> = (0..8).map(|i| mrope_axis(i, [4, 2, 2], false)).collect();
        assert_eq!(contiguous, vec![0, 0, 0, 0, 1, 1, 2, 2]);
    }

    #[test]
    fn text_positions_equal_on_all_axes_are_plain_rope() {
        let device = Device::flex();
        let pos = vec![vec![0i64, 1, 5]];
        let (cos, sin) =
            text_cos_sin(&[pos.clone(), pos.clone(), pos], 10_000.0, 8, [2, 1, 1], true, &device);
        let cos: Vec<f32> = cos.into_data().try_to_vec().unwrap();
        let sin: Vec<f32> = sin.into_data().try_to_vec().unwrap();
        let inv = inv_freq(10_000.0, 8);
        for (s, p) in [0.0f32, 1.0, 5.0].iter().enumerate() {
            for i in 0..8 {
                let a = p * inv[i % 4];
                assert!((cos[s * 8 + i] - a.cos()).abs() < 1e-6 && (sin[s * 8 + i] - a.sin()).abs() < 1e-6);
            }
        }
    }
}
