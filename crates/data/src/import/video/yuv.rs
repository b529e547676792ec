//! Planar 8-bit Y′CbCr pictures, as the decoders give them, converted to RGB.

use image::RgbImage;

use super::mp4::Colour;

/// A decoded picture: a luma plane and two chroma planes subsampled by `1 << shift` across and
/// down (4:2:0 is `[1, 1]`, 4:4:4 `[0, 0]`); no chroma planes for a monochrome picture.
pub struct Planes<'a> {
    pub width: usize,
    pub height: usize,
    pub y: &'a [u8],
    pub y_stride: usize,
    pub chroma: Option<Chroma<'a>>,
}

pub struct Chroma<'a> {
    pub u: &'a [u8],
    pub v: &'a [u8],
    pub stride: usize,
    /// log2 of the subsampling across and down.
    pub shift: [u32; 2],
}

/// The conversion's constants: luma and chroma scale and offset, and the four chroma weights.
struct Matrix {
    luma_scale: f32,
    luma_offset: f32,
    chroma_scale: f32,
    /// R from Cr, G from Cb, G from Cr, B from Cb (before `chroma_scale`).
    weights: [f32; 4],
}

impl Matrix {
    /// BT.601 unless `colour` names BT.709 (matrix 1); limited range unless it says full. An
    /// untagged stream is BT.601 limited range, as FFmpeg's swscale reads untagged `yuv420p`.
    fn of(colour: Option<Colour>) -> Self {
        let (kr, kb) = if colour.is_some_and(|c| c.matrix == 1) { (0.2126, 0.0722) } else { (0.299, 0.114) };
        let kg = 1.0 - kr - kb;
        let full = colour.is_some_and(|c| c.full_range);
        let (luma_scale, luma_offset, chroma_scale) =
            if full { (1.0, 0.0, 1.0) } else { (255.0 / 219.0, 16.0, 255.0 / 224.0) };
        Self {
            luma_scale,
            luma_offset,
            chroma_scale,
            weights: [
                2.0 * (1.0 - kr),
                -2.0 * (1.0 - kb) * kb / kg,
                -2.0 * (1.0 - kr) * kr / kg,
                2.0 * (1.0 - kb),
            ],
        }
    }
}

impl Planes<'_> {
    /// The picture in RGB. Each chroma sample covers its block of luma samples (no interpolation).
    pub fn to_rgb(&self, colour: Option<Colour>) -> RgbImage {
        let m = Matrix::of(colour);
        let mut out = vec![0u8; self.width * self.height * 3];
        for (row, pixels) in out.chunks_exact_mut(self.width * 3).enumerate() {
            let luma = &self.y[row * self.y_stride..][..self.width];
            for (col, (rgb, &y)) in pixels.chunks_exact_mut(3).zip(luma).enumerate() {
                let y = (f32::from(y) - m.luma_offset) * m.luma_scale;
                let (cb, cr) = match &self.chroma {
                    Some(c) => {
                        let at = (row >> c.shift[1]) * c.stride + (col >> c.shift[0]);
                        (
                            (f32::from(c.u[at]) - 128.0) * m.chroma_scale,
                            (f32::from(c.v[at]) - 128.0) * m.chroma_scale,
                        )
                    }
                    None => (0.0, 0.0),
                };
                let [r_cr, g_cb, g_cr, b_cb] = m.weights;
                rgb[0] = quantise(y + r_cr * cr);
                rgb[1] = quantise(y + g_cb * cb + g_cr * cr);
                rgb[2] = quantise(y + b_cb * cb);
            }
        }
        RgbImage::from_raw(self.width as u32, self.height as u32, out).unwrap_or_default()
    }
}

fn quantise(v: f32) -> u8 {
    v.round().clamp(0.0, 255.0) as u8
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Limited-range BT.601 Y′CbCr of an RGB colour, by the standard's forward equations.
    fn encode(rgb: [f64; 3]) -> [u8; 3] {
        let (kr, kb) = (0.299, 0.114);
        let y = kr * rgb[0] + (1.0 - kr - kb) * rgb[1] + kb * rgb[2];
        let cb = (rgb[2] - y) / (2.0 * (1.0 - kb));
        let cr = (rgb[0] - y) / (2.0 * (1.0 - kr));
        [
            (16.0 + 219.0 * y / 255.0).round() as u8,
            (128.0 + 224.0 * cb / 255.0).round() as u8,
            (128.0 + 224.0 * cr / 255.0).round() as u8,
        ]
    }

    #[test]
    fn bt601_limited_range_inverts_the_forward_transform() {
        for rgb in [
            [255.0, 0.0, 0.0],
            [0.0, 255.0, 0.0],
            [0.0, 0.0, 255.0],
            [200.0, 120.0, 40.0],
            [16.0, 16.0, 16.0],
        ] {
            let [y, u, v] = encode(rgb);
            let planes = Planes {
                width: 2,
                height: 2,
                y: &[y; 4],
                y_stride: 2,
                chroma: Some(Chroma { u: &[u], v: &[v], stride: 1, shift: [1, 1] }),
            };
            let image = planes.to_rgb(None);
            for pixel in image.pixels() {
                for c in 0..3 {
                    // One code of Y′CbCr rounding is at most about 1.6 codes of RGB.
                    assert!((f64::from(pixel.0[c]) - rgb[c]).abs() <= 2.0, "{rgb:?} -> {:?}", pixel.0);
                }
            }
        }
        // Limited range: 16 is black and 235 white.
        let grey = |y| {
            Planes { width: 1, height: 1, y: &[y], y_stride: 1, chroma: None }.to_rgb(None).get_pixel(0, 0).0
        };
        assert_eq!((grey(16), grey(235)), ([0; 3], [255; 3]));
    }

    #[test]
    fn chroma_blocks_and_strides_are_followed() {
        // 4 × 2 luma with a padded stride; 4:2:0 chroma: the left block red-ish, the right blue-ish.
        let y = [128, 128, 128, 128, 0, 0, 128, 128, 128, 128, 0, 0];
        let (u, v) = ([100, 200, 9], [200, 100, 9]);
        let planes = Planes {
            width: 4,
            height: 2,
            y: &y,
            y_stride: 6,
            chroma: Some(Chroma { u: &u, v: &v, stride: 3, shift: [1, 1] }),
        };
        let image = planes.to_rgb(None);
        for row in 0..2 {
            let (left, right) = (image.get_pixel(1, row).0, image.get_pixel(2, row).0);
            assert!(left[0] > left[2] && right[2] > right[0], "{left:?} {right:?}");
            assert_eq!(image.get_pixel(0, row), image.get_pixel(1, row));
        }
        // BT.709 full range reads the same codes as other colours.
        let full = planes.to_rgb(Some(Colour { matrix: 1, full_range: true }));
        assert_ne!(full.get_pixel(0, 0), image.get_pixel(0, 0));
    }
}
