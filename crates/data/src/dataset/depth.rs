//! Depth images on disk (format version 2): 16-bit grey PNG, millimetres along the optical axis.
//!
//! A stored value `v` is the depth rounded to the nearest millimetre, `0` means no surface within
//! range (the renderer's `f32::INFINITY`), and finite depths that round past 65,535 mm (65.535 m)
//! are stored as 65,535. A finite depth that rounds to 0 mm is stored as 1 mm, so a surface
//! never reads back as "no surface".

use std::path::Path;

use image::codecs::png::{CompressionType, FilterType, PngEncoder};
use image::{ColorType, DynamicImage, ImageBuffer, ImageDecoder, ImageFormat, ImageReader, Luma};

use crate::camera::CameraSpec;

/// Directory of the depth images inside a dataset: `depth/<key>/<step:05>_<camera>.png`.
pub const DEPTH_DIR: &str = "depth";

/// Stored value meaning "no surface within range".
pub const NO_SURFACE_MM: u16 = 0;

/// Depth in metres (finite and ≥ 0, or `f32::INFINITY` for no surface) as the stored
/// millimetres; `None` for NaN, negative values and `-∞`.
pub fn metres_to_millimetres(depth: f32) -> Option<u16> {
    if depth.is_nan() || depth < 0.0 {
        None
    } else if depth == f32::INFINITY {
        Some(NO_SURFACE_MM)
    } else {
        // f32 · 1000 is exact in f64; the clamp keeps a surface at ≥ 1 mm and saturates far ones.
        Some((f64::from(depth) * 1000.0).round().clamp(1.0, f64::from(u16::MAX)) as u16)
    }
}

/// Stored millimetres as depth in metres: `f32::INFINITY` for 0 (no surface).
pub fn millimetres_to_metres(millimetres: u16) -> f32 {
    if millimetres == NO_SURFACE_MM { f32::INFINITY } else { f32::from(millimetres) / 1000.0 }
}

/// Metres (row-major) as stored millimetres; `Err` names the first bad pixel as `(col, row)` with
/// its value.
pub(crate) fn encode_millimetres(depth: &[f32], width: usize) -> Result<Vec<u16>, String> {
    depth
        .iter()
        .enumerate()
        .map(|(i, &d)| {
            metres_to_millimetres(d).ok_or_else(|| {
                format!(
                    "pixel (col {}, row {}) is {d}; depth must be metres ≥ 0, or +inf for no surface",
                    i % width.max(1),
                    i / width.max(1)
                )
            })
        })
        .collect()
}

/// The PNG bytes of a `width` × `height` image of stored millimetres (row-major).
pub(crate) fn encode_png(width: u32, height: u32, millimetres: Vec<u16>) -> Result<Vec<u8>, String> {
    let image: ImageBuffer<Luma<u16>, Vec<u16>> = ImageBuffer::from_raw(width, height, millimetres)
        .ok_or_else(|| format!("{width}x{height} depth image needs {} values", width * height))?;
    let mut bytes = Vec::new();
    let encoder = PngEncoder::new_with_quality(&mut bytes, CompressionType::Fast, FilterType::Adaptive);
    image.write_with_encoder(encoder).map_err(|e| format!("cannot encode PNG: {e}"))?;
    Ok(bytes)
}

/// Opens a depth PNG and checks its header: 16-bit grey, `camera`'s size.
fn open_checked(path: &Path, camera: &CameraSpec) -> Result<impl ImageDecoder, String> {
    let mut reader = ImageReader::open(path).map_err(|e| format!("cannot open: {e}"))?;
    reader.set_format(ImageFormat::Png);
    let decoder = reader.into_decoder().map_err(|e| format!("cannot decode as PNG: {e}"))?;
    if decoder.color_type() != ColorType::L16 {
        return Err(format!("is {:?}; a depth image is 16-bit grey (L16)", decoder.color_type()));
    }
    if decoder.dimensions() != (camera.width, camera.height) {
        return Err(format!(
            "is {:?}; camera {:?} is {}x{}",
            decoder.dimensions(),
            camera.name,
            camera.width,
            camera.height
        ));
    }
    Ok(decoder)
}

/// Checks a depth PNG's header (16-bit grey, `camera`'s size) without decoding its pixels.
pub(crate) fn check_header(path: &Path, camera: &CameraSpec) -> Result<(), String> {
    open_checked(path, camera).map(drop)
}

/// Reads a depth PNG of `camera`'s size as stored millimetres, row-major.
pub(crate) fn read_millimetres(path: &Path, camera: &CameraSpec) -> Result<Vec<u16>, String> {
    let decoder = open_checked(path, camera)?;
    match DynamicImage::from_decoder(decoder).map_err(|e| format!("cannot decode as PNG: {e}"))? {
        DynamicImage::ImageLuma16(image) => Ok(image.into_raw()),
        other => Err(format!("decoded as {:?}; a depth image is 16-bit grey (L16)", other.color())),
    }
}

/// Reads a depth PNG of `camera`'s size as metres along the optical axis, row-major.
pub(crate) fn read_metres(path: &Path, camera: &CameraSpec) -> Result<Vec<f32>, String> {
    Ok(read_millimetres(path, camera)?.into_iter().map(millimetres_to_metres).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn decode_png(bytes: &[u8]) -> Vec<u16> {
        let reader = ImageReader::with_format(std::io::Cursor::new(bytes), ImageFormat::Png);
        reader.decode().unwrap().into_luma16().into_raw()
    }

    #[test]
    fn millimetres_round_and_saturate() {
        assert_eq!(metres_to_millimetres(f32::INFINITY), Some(0));
        assert_eq!(metres_to_millimetres(1.2344), Some(1234));
        assert_eq!(metres_to_millimetres(1.2346), Some(1235));
        assert_eq!(metres_to_millimetres(0.0), Some(1));
        assert_eq!(metres_to_millimetres(65.535), Some(u16::MAX));
        assert_eq!(metres_to_millimetres(70.0), Some(u16::MAX));
        assert_eq!(metres_to_millimetres(f32::MAX), Some(u16::MAX));
        for bad in [f32::NAN, -0.001, f32::NEG_INFINITY] {
            assert_eq!(metres_to_millimetres(bad), None, "{bad}");
        }
        assert_eq!(millimetres_to_metres(0), f32::INFINITY);
        assert_eq!(millimetres_to_metres(1500), 1.5);
    }

    #[test]
    fn png_keeps_all_sixteen_bits() {
        let values = vec![0, 1, 255, 256, 4097, 65534, 65535, 12345];
        let bytes = encode_png(4, 2, values.clone()).unwrap();
        assert_eq!(decode_png(&bytes), values);
        assert!(encode_png(3, 3, values).is_err());
    }

    #[test]
    fn bad_pixels_are_named() {
        let err = encode_millimetres(&[1.0, 2.0, 3.0, f32::NAN], 3).unwrap_err();
        assert!(err.contains("col 0, row 1") && err.contains("NaN"), "{err}");
    }
}
