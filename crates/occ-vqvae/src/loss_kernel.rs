//! CPU kernels in `f32` for the VQ-VAE's two occupancy losses, each returning its value and its
//! gradient with respect to the logits in one pass (rows in parallel), where burn composes each
//! from several operations on one thread and sorts the Lovász errors with their indices. The
//! formulas are [`loss`](crate::loss)'s; the gradients are those burn's autodiff gives there
//! (`relu`'s is 0 at 0), except between tied Lovász errors, which the two order differently (the
//! loss does not depend on that order; here ties go by index). Partial sums are added in a fixed
//! order, so the results do not depend on how rayon splits the work.

use multiversion::multiversion;
use rayon::prelude::*;

use crate::vector_math::{BLOCK, LANES, exp, ln_1p_unit};

/// `mean(softplus(x) − x·z)` over every element and its gradient `(sigmoid(x) − z) / n`;
/// `logits` and `targets` of one length `n > 0`.
pub fn bce_with_logits(logits: &[f32], targets: &[f32]) -> (f32, Vec<f32>) {
    assert!(!logits.is_empty() && logits.len() == targets.len(), "logits and targets of one length");
    let n = logits.len() as f32;
    let mut gradient = vec![0.0f32; logits.len()];
    const CHUNK: usize = 16 * 1024;
    let sums: Vec<f64> = gradient
        .par_chunks_mut(CHUNK)
        .zip(logits.par_chunks(CHUNK).zip(targets.par_chunks(CHUNK)))
        .map(|(gradient, (logits, targets))| bce_chunk(gradient, logits, targets, n))
        .collect();
    ((sums.iter().sum::<f64>() / n as f64) as f32, gradient)
}

/// One chunk of [`bce_with_logits`]: writes the gradient, returns the sum of the losses. One
/// `e^−|x|` serves both: `softplus(x) = max(x, 0) + ln(1 + e^−|x|)`, and `sigmoid(x)` is
/// `1 / (1 + e^−|x|)` for `x ≥ 0`, `e^−|x| / (1 + e^−|x|)` below.
#[multiversion(targets("x86_64+avx512f+avx512bw+avx512vl+avx2+fma", "x86_64+avx2+fma"))]
fn bce_chunk(gradient: &mut [f32], logits: &[f32], targets: &[f32], n: f32) -> f64 {
    let element = |x: f32, z: f32| {
        let e = exp(-x.abs());
        let softplus = x.max(0.0) + ln_1p_unit(e);
        let r = 1.0 / (1.0 + e);
        let sigmoid = if x >= 0.0 { r } else { e * r };
        (softplus - x * z, (sigmoid - z) / n)
    };
    // `f32` lanes per block, added into an `f64` total.
    let mut sum = 0.0f64;
    let blocks = gradient.chunks_mut(BLOCK);
    for ((gradient, logits), targets) in blocks.zip(logits.chunks(BLOCK)).zip(targets.chunks(BLOCK)) {
        let mut lanes = [0.0f32; LANES];
        let done = gradient.len() / LANES * LANES;
        let mut chunks = gradient.chunks_exact_mut(LANES);
        for ((g, x), z) in chunks.by_ref().zip(logits.chunks_exact(LANES)).zip(targets.chunks_exact(LANES)) {
            for lane in 0..LANES {
                let (loss, slope) = element(x[lane], z[lane]);
                lanes[lane] += loss;
                g[lane] = slope;
            }
        }
        for ((g, &x), &z) in chunks.into_remainder().iter_mut().zip(&logits[done..]).zip(&targets[done..]) {
            let (loss, slope) = element(x, z);
            sum += loss as f64;
            *g = slope;
        }
        sum += lanes.iter().map(|&v| v as f64).sum::<f64>();
    }
    sum
}

/// The mean over `rows` rows (`logits`, `labels` `[rows, P]`, `P > 0`, labels 0/1) of each row's
/// flat binary Lovász hinge, `Σ_k relu(e_(k)) · g_k` with hinge errors `e = 1 − logit · (2·label − 1)`
/// sorted in decreasing order and `g` the Lovász extension's gradient of the sorted labels
/// ([`lovasz_grad`](crate::loss::lovasz_grad)); and its gradient.
pub fn lovasz_hinge_rows(logits: &[f32], labels: &[f32], rows: usize) -> (f32, Vec<f32>) {
    assert!(
        rows > 0 && !logits.is_empty() && logits.len() == labels.len() && logits.len().is_multiple_of(rows),
        "logits and labels [rows, P] of one shape"
    );
    let p = logits.len() / rows;
    let mut gradient = vec![0.0f32; logits.len()];
    let losses: Vec<f64> = gradient
        .par_chunks_mut(p)
        .zip(logits.par_chunks(p).zip(labels.par_chunks(p)))
        .map(|(gradient, (logits, labels))| {
            let sign = |i: usize| 2.0 * labels[i] - 1.0;
            let errors: Vec<f32> = logits.iter().enumerate().map(|(i, &x)| 1.0 - x * sign(i)).collect();
            let positives = labels.iter().map(|&l| l as f64).sum::<f64>();
            let (mut seen_positive, mut seen_negative, mut previous, mut loss) =
                (0.0f64, 0.0f64, 0.0f64, 0.0f64);
            for i in decreasing_order(&errors) {
                let error = errors[i as usize];
                let label = labels[i as usize] as f64;
                seen_positive += label;
                seen_negative += 1.0 - label;
                let jaccard = 1.0 - (positives - seen_positive) / (positives + seen_negative);
                let g = jaccard - previous;
                previous = jaccard;
                // A NaN error makes the loss NaN, as burn's operations do.
                if error > 0.0 || error.is_nan() {
                    loss += error as f64 * g;
                    gradient[i as usize] = (-g * sign(i as usize) as f64 / rows as f64) as f32;
                }
            }
            loss
        })
        .collect();
    ((losses.iter().sum::<f64>() / rows as f64) as f32, gradient)
}

/// The indices of `keys` by decreasing key in [`f32::total_cmp`]'s order, ties by increasing
/// index: a stable least-significant-digit radix sort of the keys' bits, three passes of 11 bits
/// (a few times faster than a comparison sort at the VQ-VAE's 153,600 values a row).
fn decreasing_order(keys: &[f32]) -> Vec<u32> {
    const BITS: usize = 11;
    const BUCKETS: usize = 1 << BITS;
    // Bits that order as `total_cmp` does (sign flipped, negatives' other bits flipped too),
    // inverted for a decreasing order.
    let decreasing = |v: f32| {
        let bits = v.to_bits();
        !(bits ^ (((bits as i32 >> 31) as u32) | 0x8000_0000))
    };
    let mut items: Vec<(u32, u32)> =
        keys.iter().enumerate().map(|(i, &v)| (decreasing(v), i as u32)).collect();
    let mut sorted = vec![(0u32, 0u32); items.len()];
    for pass in 0..32usize.div_ceil(BITS) {
        let digit = |key: u32| (key >> (pass * BITS)) as usize % BUCKETS;
        let mut next = [0usize; BUCKETS];
        items.iter().for_each(|&(key, _)| next[digit(key)] += 1);
        let mut start = 0;
        for slot in next.iter_mut() {
            (*slot, start) = (start, start + *slot);
        }
        for &item in &items {
            let bucket = &mut next[digit(item.0)];
            sorted[*bucket] = item;
            *bucket += 1;
        }
        std::mem::swap(&mut items, &mut sorted);
    }
    items.into_iter().map(|(_, index)| index).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_lovasz_row_by_hand() {
        // Errors 1 − x·s: [0.5, 0.8, −1.0, 0.9]; sorted: 0.9 (label 1), 0.8 (0), 0.5 (1), −1.0 (0).
        // Two positives; the Jaccard loss after each: 1 − 1/2, 1 − 1/3, 1 − 0/3, 1 − 0/4, so
        // g = [1/2, 1/6, 1/3, 0], and the loss 0.9/2 + 0.8/6 + 0.5/3 = 0.75.
        let (loss, gradient) = lovasz_hinge_rows(&[0.5, -0.2, -2.0, 0.1], &[1.0, 0.0, 0.0, 1.0], 1);
        assert!((loss - 0.75).abs() < 1e-6, "{loss}");
        // ∂/∂x_i = −g · s_i where the error is positive.
        let expected = [-1.0 / 3.0, 1.0 / 6.0, 0.0, -0.5];
        for (g, e) in gradient.iter().zip(expected) {
            assert!((g - e).abs() < 1e-6, "{gradient:?}");
        }
        // Two rows: the mean of the rows' losses, each gradient halved.
        let (two, halves) = lovasz_hinge_rows(
            &[0.5, -0.2, -2.0, 0.1, 0.5, -0.2, -2.0, 0.1],
            &[1.0, 0.0, 0.0, 1.0].repeat(2),
            2,
        );
        assert!((two - 0.75).abs() < 1e-6 && (halves[3] + 0.25).abs() < 1e-6, "{two} {halves:?}");
    }

    #[test]
    fn the_radix_order_is_the_comparison_order() {
        // Ties, both zeros, infinities, NaN, subnormals, and enough values for every digit.
        let mut keys =
            vec![0.5, -0.0, 0.0, 0.5, f32::INFINITY, f32::NEG_INFINITY, f32::NAN, 1e-40, -1e-40, -3.0];
        keys.extend((0..5000).map(|i| ((i * 7919 % 1013) as f32 - 500.0) * 0.37));
        let mut expected: Vec<u32> = (0..keys.len() as u32).collect();
        expected.sort_by(|&a, &b| keys[b as usize].total_cmp(&keys[a as usize]).then(a.cmp(&b)));
        assert_eq!(decreasing_order(&keys), expected);
    }

    #[test]
    fn bce_by_hand() {
        let (loss, gradient) = bce_with_logits(&[0.0, 2.0], &[1.0, 0.0]);
        let expected = (2f32.ln() + (1.0 + 2f32.exp()).ln()) / 2.0;
        assert!((loss - expected).abs() < 1e-6, "{loss}");
        let sigmoid2 = 1.0 / (1.0 + (-2f32).exp());
        assert!(
            (gradient[0] - (0.5 - 1.0) / 2.0).abs() < 1e-6 && (gradient[1] - sigmoid2 / 2.0).abs() < 1e-6
        );
    }
}
