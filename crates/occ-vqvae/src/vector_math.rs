//! Branch-free `f32` elementary functions that the compiler can vectorise: a kernel loop that
//! calls `f32::exp` stays scalar (one libm call per element), one that calls [`exp`] runs eight
//! lanes at a time where the loop is compiled for AVX2 (the kernels' inner loops are
//! multiversioned: `#[multiversion(targets("x86_64+avx2+fma"))]`, chosen at run time).

/// `e^x` to within 2 ulp on `[−87.3, 88.3]` (Cephes' `expf`: `x = n · ln 2 + r`, `|r| ≤ ln 2 / 2`,
/// a degree-7 polynomial for `e^r`, then `2^n` in the exponent bits). Below the range the result is
/// `e^−87.3 ≈ 1.2e−38` (not a subnormal or 0), above it `e^88.3`; NaN stays NaN.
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
    if x.is_nan() { x } else { scaled }
}

/// `1 / (1 + e^−x)`.
#[inline(always)]
pub fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + exp(-x))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exp_is_within_two_ulp_of_the_double_precision_value() {
        let mut worst = 0.0f64;
        for i in 0..=200_000 {
            let x = -87.3 + (88.3 + 87.3) * i as f64 / 200_000.0;
            let (got, want) = (exp(x as f32) as f64, (x as f32 as f64).exp());
            let ulp = (want as f32).next_up() as f64 - want as f32 as f64;
            worst = worst.max((got - want).abs() / ulp);
        }
        assert!(worst <= 2.0, "worst error {worst} ulp");
        assert_eq!(exp(0.0), 1.0);
    }

    #[test]
    fn exp_saturates_outside_its_range_and_keeps_nan() {
        assert_eq!(exp(-1000.0), exp(-87.3));
        assert!(exp(-1000.0) > 0.0 && exp(-1000.0) < 2e-38);
        assert_eq!(exp(1000.0), exp(88.3));
        assert!(exp(f32::NAN).is_nan());
        assert_eq!(sigmoid(1000.0), 1.0);
        assert!(sigmoid(-1000.0) < 1e-37);
        assert!((sigmoid(0.5) as f64 - 1.0 / (1.0 + (-0.5f64).exp())).abs() < 1e-7);
    }
}
