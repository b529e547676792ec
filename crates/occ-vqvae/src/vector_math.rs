//! Branch-free `f32` elementary functions that the compiler can vectorise: a kernel loop that
//! calls `f32::exp` stays scalar (one libm call per element), one that calls [`exp`] runs eight
//! lanes at a time where the loop is compiled for AVX2 and sixteen for AVX-512 (the kernels'
//! inner loops are multiversioned for both, chosen at run time).

/// Lanes of the kernels' vectorised partial sums (eight `f32` in an AVX register).
pub const LANES: usize = 8;
/// Elements whose `f32` lane sums a kernel adds into its `f64` totals at once, so that a long sum
/// keeps `f64` accuracy while its inner loop runs on `f32` lanes.
pub const BLOCK: usize = 32 * LANES;

/// `e^x` to within 2 ulp on `[−87.3, 88.3]` (Cephes' `expf`: `x = n · ln 2 + r`, `|r| ≤ ln 2 / 2`,
/// a degree-7 polynomial for `e^r`, then `2^n` in the exponent bits); 0 below the range (where
/// `e^x` is under `1.2e−38`), `+∞` above it; NaN stays NaN.
#[inline(always)]
pub fn exp(x: f32) -> f32 {
    const LOG2_E: f32 = std::f32::consts::LOG2_E;
    // ln 2 split in two, the first with few mantissa bits, so that `n · LN2_HIGH` is exact.
    const LN2_HIGH: f32 = 0.693_359_4;
    const LN2_LOW: f32 = -2.121_944_4e-4;
    // Adding 1.5 · 2^23 rounds to an integer (ties to even) held in the low mantissa bits: `n`
    // without a float-to-integer conversion, which does not vectorise.
    const ROUND: f32 = 12_582_912.0;
    let clamped = x.clamp(-87.3, 88.3);
    let shifted = clamped * LOG2_E + ROUND;
    let n = shifted - ROUND;
    let r = clamped - n * LN2_HIGH - n * LN2_LOW;
    let mut p = 1.987_569_1e-4;
    p = p * r + 1.398_199_9e-3;
    p = p * r + 8.333_452e-3;
    p = p * r + 4.166_579_6e-2;
    p = p * r + 1.666_666_5e-1;
    p = p * r + 0.5;
    let e_r = p * r * r + r + 1.0;
    // `2^n`: `n + 127` in the exponent bits (`shifted`'s bits are those of `ROUND` plus `n`).
    let two_n = f32::from_bits(shifted.to_bits().wrapping_sub(ROUND.to_bits() - 127) << 23);
    let scaled = e_r * two_n;
    match x {
        x if x < -87.3 => 0.0,
        x if x > 88.3 => f32::INFINITY,
        x if x.is_nan() => x,
        _ => scaled,
    }
}

/// `ln(1 + u)` for `0 ≤ u ≤ 1` to within 2 ulp (Cephes' `logf` on `1 + u = m · 2^e`,
/// `√½ ≤ m < √2`, plus the rounding error of `1 + u`, `(u − (v − 1)) / v`, so that a small `u`
/// keeps its digits).
#[inline(always)]
pub fn ln_1p_unit(u: f32) -> f32 {
    const LN2_HIGH: f32 = 0.693_359_4;
    const LN2_LOW: f32 = -2.121_944_4e-4;
    let v = 1.0 + u;
    let correction = (u - (v - 1.0)) / v;
    let high = v > std::f32::consts::SQRT_2;
    let (m, e) = if high { (v * 0.5, 1.0) } else { (v, 0.0) };
    let f = m - 1.0;
    let z = f * f;
    let mut p = 7.037_683_6e-2;
    p = p * f - 1.151_461_1e-1;
    p = p * f + 1.167_699_9e-1;
    p = p * f - 1.242_014_1e-1;
    p = p * f + 1.424_932_3e-1;
    p = p * f - 1.666_805_8e-1;
    p = p * f + 2.000_071_4e-1;
    p = p * f - 2.499_999_4e-1;
    p = p * f + 0.333_333_3;
    let y = f * z * p + e * LN2_LOW - 0.5 * z;
    f + y + e * LN2_HIGH + correction
}

/// `1 / (1 + e^−x)`.
#[inline(always)]
pub fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + exp(-x))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The largest error of `f` against `reference` (in `f64`) over `points`, in ulp of the
    /// `f32` result.
    fn worst_ulp(points: impl Iterator<Item = f64>, f: fn(f32) -> f32, reference: fn(f64) -> f64) -> f64 {
        points
            .map(|x| {
                let x = x as f32;
                let (got, want) = (f(x) as f64, reference(x as f64));
                let ulp = (want as f32).next_up() as f64 - want as f32 as f64;
                (got - want).abs() / ulp
            })
            .fold(0.0, f64::max)
    }

    #[test]
    fn exp_is_within_two_ulp_of_the_double_precision_value() {
        let points = (0..=200_000).map(|i| -87.3 + (88.3 + 87.3) * i as f64 / 200_000.0);
        let worst = worst_ulp(points, exp, f64::exp);
        assert!(worst <= 2.0, "worst error {worst} ulp");
        assert_eq!(exp(0.0), 1.0);
    }

    #[test]
    fn ln_1p_is_within_two_ulp_on_the_unit_interval() {
        let small = (0..200).map(|i| 1e-30f64 * 1.4f64.powi(i));
        let uniform = (0..=200_000).map(|i| i as f64 / 200_000.0);
        let worst = worst_ulp(small.chain(uniform).filter(|&u| u <= 1.0), ln_1p_unit, f64::ln_1p);
        assert!(worst <= 2.0, "worst error {worst} ulp");
        assert_eq!(ln_1p_unit(0.0), 0.0);
    }

    #[test]
    fn exp_is_zero_below_its_range_infinite_above_and_keeps_nan() {
        assert_eq!((exp(-1000.0), exp(f32::NEG_INFINITY)), (0.0, 0.0));
        assert_eq!((exp(1000.0), exp(f32::INFINITY)), (f32::INFINITY, f32::INFINITY));
        assert!(exp(f32::NAN).is_nan());
        assert_eq!((sigmoid(1000.0), sigmoid(-1000.0)), (1.0, 0.0));
        // silu(−∞) is NaN, as burn's `silu` gives it.
        assert!((f32::NEG_INFINITY * sigmoid(f32::NEG_INFINITY)).is_nan());
        assert!((sigmoid(0.5) as f64 - 1.0 / (1.0 + (-0.5f64).exp())).abs() < 1e-7);
    }
}
