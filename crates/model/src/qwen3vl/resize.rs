//! Antialiased bicubic resizing of 8-bit RGB images, bit-exact to PyTorch's CPU kernel for
//! `uint8` (`F.interpolate(mode="bicubic", antialias=True)`, which torchvision's `resize` and so
//! transformers' torchvision-backed image processors call).
//!
//! The kernel is separable: a horizontal pass into an 8-bit buffer, then a vertical pass. Each
//! output pixel's filter taps are PIL's (Keys cubic with a = -0.5, support scaled by the
//! downscaling factor, normalised to sum 1), computed in f64 and then quantised to 16-bit
//! fixed point with a per-axis precision; sums are rounded half up, shifted and clamped to
//! 0..=255. PIL's own resize uses 22-bit weights and so differs from this by one level here and
//! there.

use image::RgbImage;

/// The taps of one axis: for each output index, the first input index and the weights.
struct Taps {
    starts: Vec<usize>,
    /// `[output, size]`, fixed point with `precision` fractional bits.
    weights: Vec<i32>,
    size: usize,
    precision: u32,
}

/// PyTorch's antialiasing bicubic filter (Keys, a = -0.5).
fn cubic(x: f64) -> f64 {
    const A: f64 = -0.5;
    let x = x.abs();
    if x < 1.0 {
        ((A + 2.0) * x - (A + 3.0)) * x * x + 1.0
    } else if x < 2.0 {
        ((A * x - 5.0 * A) * x + 8.0 * A) * x - 4.0 * A
    } else {
        0.0
    }
}

impl Taps {
    /// Taps mapping `input` samples to `output` samples (both > 0), as
    /// `_compute_index_ranges_int16_weights` computes them.
    fn new(input: usize, output: usize) -> Self {
        let scale = input as f64 / output as f64;
        let support = if scale >= 1.0 { 2.0 * scale } else { 2.0 };
        let size = support.ceil() as usize * 2 + 1;
        let inverse = if scale >= 1.0 { 1.0 / scale } else { 1.0 };
        let mut starts = Vec::with_capacity(output);
        let mut float = vec![0.0f64; output * size];
        let mut max_weight = 0.0f64;
        for i in 0..output {
            let center = scale * (i as f64 + 0.5);
            let start = ((center - support + 0.5) as i64).max(0);
            let count = (((center + support + 0.5) as i64).min(input as i64) - start).clamp(0, size as i64);
            let row = &mut float[i * size..(i + 1) * size];
            for (j, w) in row.iter_mut().take(count as usize).enumerate() {
                *w = cubic((j as f64 + start as f64 - center + 0.5) * inverse);
            }
            let total: f64 = row.iter().sum();
            if total != 0.0 {
                for w in row.iter_mut() {
                    *w /= total;
                    max_weight = max_weight.max(*w);
                }
            }
            starts.push(start as usize);
        }
        // The largest precision whose biggest weight still fits in 15 bits.
        let mut precision = 0u32;
        while precision < 22 {
            let next = (0.5 + max_weight * f64::from(1u32 << (precision + 1))) as i64;
            if next >= 1 << 15 {
                break;
            }
            precision += 1;
        }
        let unit = f64::from(1u32 << precision);
        let weights = float
            .iter()
            .map(|&w| {
                let v = w * unit;
                if v < 0.0 { (v - 0.5) as i32 } else { (v + 0.5) as i32 }
            })
            .collect();
        Self { starts, weights, size, precision }
    }

    /// One output sample from the input samples `at(k)` of this axis.
    fn apply(&self, out: usize, at: impl Fn(usize) -> u8) -> u8 {
        let weights = &self.weights[out * self.size..(out + 1) * self.size];
        let start = self.starts[out];
        let mut sum = (1i32 << self.precision) >> 1;
        for (k, &w) in weights.iter().enumerate() {
            if w != 0 {
                sum += w * i32::from(at(start + k));
            }
        }
        (sum >> self.precision).clamp(0, 255) as u8
    }
}

/// `image` resized to `height × width` (both > 0). An axis whose size does not change is
/// copied, as in PyTorch.
pub fn resize_bicubic_antialias(image: &RgbImage, height: u32, width: u32) -> RgbImage {
    let (w0, h0) = image.dimensions();
    let horizontal = if width != w0 {
        let taps = Taps::new(w0 as usize, width as usize);
        RgbImage::from_fn(width, h0, |x, y| {
            let mut px = [0u8; 3];
            for (c, v) in px.iter_mut().enumerate() {
                *v = taps.apply(x as usize, |k| image.get_pixel(k as u32, y)[c]);
            }
            image::Rgb(px)
        })
    } else {
        image.clone()
    };
    if height == h0 {
        return horizontal;
    }
    let taps = Taps::new(h0 as usize, height as usize);
    RgbImage::from_fn(width, height, |x, y| {
        let mut px = [0u8; 3];
        for (c, v) in px.iter_mut().enumerate() {
            *v = taps.apply(y as usize, |k| horizontal.get_pixel(x, k as u32)[c]);
        }
        image::Rgb(px)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unchanged_size_is_a_copy_and_taps_sum_to_one() {
        let image = RgbImage::from_fn(5, 4, |x, y| image::Rgb([(x * 40) as u8, (y * 60) as u8, 7]));
        assert_eq!(resize_bicubic_antialias(&image, 4, 5), image);
        for (input, output) in [(100, 48), (20, 32), (7, 3), (3, 7)] {
            let taps = Taps::new(input, output);
            for out in 0..output {
                let sum: i32 = taps.weights[out * taps.size..(out + 1) * taps.size].iter().sum();
                let unit = 1i32 << taps.precision;
                assert!((sum - unit).abs() <= taps.size as i32, "{input}->{output}: {sum} vs {unit}");
            }
        }
    }

    #[test]
    fn a_constant_image_stays_constant() {
        let image = RgbImage::from_pixel(37, 23, image::Rgb([200, 3, 128]));
        let out = resize_bicubic_antialias(&image, 48, 16);
        assert!(out.pixels().all(|p| p.0 == [200, 3, 128]));
    }
}
