//! A step's multipart body: its JSON part and one image per camera, read within the body limit
//! and decoded only after their headers have been checked against the cameras (so a small file
//! that claims a huge image is refused before any pixel is allocated).

use std::collections::BTreeMap;
use std::io::Cursor;

use axum::body::Bytes;
use axum::extract::Multipart;
use axum::extract::multipart::MultipartError;
use axum::http::StatusCode;
use data::CameraSpec;
use image::{ImageFormat, ImageReader, Limits, RgbImage};

use crate::error::ApiError;

/// The parts of a multipart body, by name.
#[derive(Debug, Default)]
pub struct Parts {
    /// The `json` part's bytes, when present.
    pub json: Option<Bytes>,
    /// Every other part: name → bytes.
    pub files: BTreeMap<String, Bytes>,
}

/// Reads every part of `multipart`. A part without a name or a name given twice is refused; a
/// body cut short or over the limit is refused with multer's reason.
pub async fn read_parts(mut multipart: Multipart) -> Result<Parts, ApiError> {
    let mut parts = Parts::default();
    while let Some(field) = multipart.next_field().await.map_err(multipart_error)? {
        let Some(name) = field.name().map(str::to_owned) else {
            return Err(ApiError::bad_request("bad_multipart", "a multipart part has no name"));
        };
        let bytes = field.bytes().await.map_err(multipart_error)?;
        let duplicate = if name == "json" {
            parts.json.replace(bytes).is_some()
        } else {
            parts.files.insert(name.clone(), bytes).is_some()
        };
        if duplicate {
            return Err(ApiError::bad_request("bad_multipart", format!("part `{name}` is given twice")));
        }
    }
    Ok(parts)
}

fn multipart_error(e: MultipartError) -> ApiError {
    let status = e.status();
    let code = if status == StatusCode::PAYLOAD_TOO_LARGE { "body_too_large" } else { "bad_multipart" };
    ApiError::new(status, code, format!("the multipart body: {}", e.body_text()))
}

/// How a decoded frame must fit its camera.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Fit {
    /// Exactly the camera's width and height (the native API).
    Exact,
    /// Any size up to `max` pixels a side, resized to the camera's (the compatibility routes,
    /// whose clients send their own camera's resolution).
    Resize { max: u32 },
}

/// One camera's frame from `part` (JPEG or PNG), checked against `camera` as `fit` says.
/// `swap_red_blue` undoes a client that sends BGR pixels as RGB (StreamVLN's).
pub fn decode_frame(
    part: &str,
    bytes: &[u8],
    camera: &CameraSpec,
    fit: Fit,
    swap_red_blue: bool,
) -> Result<RgbImage, ApiError> {
    let bad = |message: String| ApiError::unprocessable("bad_image", format!("part `{part}`: {message}"));
    let reader = || {
        ImageReader::new(Cursor::new(bytes))
            .with_guessed_format()
            .map_err(|e| bad(format!("cannot read the image: {e}")))
    };
    let probe = reader()?;
    let format = probe.format();
    if !matches!(format, Some(ImageFormat::Jpeg | ImageFormat::Png)) {
        return Err(ApiError::new(
            StatusCode::UNSUPPORTED_MEDIA_TYPE,
            "bad_image",
            format!(
                "part `{part}`: expected a JPEG or PNG image, got {}",
                format.map_or("unknown data".into(), |f| format!("{f:?}"))
            ),
        ));
    }
    let (width, height) =
        probe.into_dimensions().map_err(|e| bad(format!("cannot read the image header: {e}")))?;
    let (max_width, max_height) = match fit {
        Fit::Exact => (camera.width, camera.height),
        Fit::Resize { max } => (max, max),
    };
    let fits = match fit {
        Fit::Exact => (width, height) == (camera.width, camera.height),
        Fit::Resize { .. } => width <= max_width && height <= max_height && width > 0 && height > 0,
    };
    if !fits {
        let expected = match fit {
            Fit::Exact => format!("camera `{}` is {} × {}", camera.name, camera.width, camera.height),
            Fit::Resize { max } => format!("at most {max} × {max} pixels are accepted"),
        };
        return Err(bad(format!("the image is {width} × {height}; {expected}")));
    }
    let mut limits = Limits::default();
    limits.max_image_width = Some(max_width);
    limits.max_image_height = Some(max_height);
    let mut decoder = reader()?;
    decoder.limits(limits);
    let mut image = decoder.decode().map_err(|e| bad(format!("cannot decode the image: {e}")))?.to_rgb8();
    if swap_red_blue {
        for pixel in image.pixels_mut() {
            pixel.0.swap(0, 2);
        }
    }
    Ok(data::import::fit_to_camera(image, camera))
}

/// The frames of a native step, one per camera in the model's view order: each camera's part
/// is named after it, and no other file part is allowed.
pub fn camera_frames(
    files: &BTreeMap<String, Bytes>,
    cameras: &[CameraSpec],
) -> Result<Vec<RgbImage>, ApiError> {
    let names = || cameras.iter().map(|c| format!("`{}`", c.name)).collect::<Vec<_>>().join(", ");
    if let Some(unknown) = files.keys().find(|k| !cameras.iter().any(|c| &c.name == *k)) {
        return Err(ApiError::bad_request(
            "bad_multipart",
            format!(
                "unknown part `{unknown}`; a step has a `json` part and one image per camera: {}",
                names()
            ),
        ));
    }
    cameras
        .iter()
        .map(|camera| {
            let bytes = files.get(&camera.name).ok_or_else(|| {
                ApiError::bad_request(
                    "bad_multipart",
                    format!(
                        "no image for camera `{}`; a step has one image part per camera: {}",
                        camera.name,
                        names()
                    ),
                )
            })?;
            decode_frame(&camera.name, bytes, camera, Fit::Exact, false)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn camera() -> CameraSpec {
        CameraSpec::from_hfov("front", 8, 6, 1.5, data::CameraMount::default())
    }

    fn encoded(width: u32, height: u32, format: ImageFormat) -> Vec<u8> {
        let image = RgbImage::from_fn(width, height, |x, y| image::Rgb([x as u8 * 10, y as u8 * 20, 7]));
        let mut out = Cursor::new(Vec::new());
        image.write_to(&mut out, format).unwrap();
        out.into_inner()
    }

    #[test]
    fn a_png_of_the_cameras_size_decodes_to_its_pixels() {
        let bytes = encoded(8, 6, ImageFormat::Png);
        let frame = decode_frame("front", &bytes, &camera(), Fit::Exact, false).unwrap();
        assert_eq!(frame.get_pixel(3, 2).0, [30, 40, 7]);
        let swapped = decode_frame("front", &bytes, &camera(), Fit::Exact, true).unwrap();
        assert_eq!(swapped.get_pixel(3, 2).0, [7, 40, 30]);
    }

    #[test]
    fn a_wrong_size_or_format_is_refused_naming_the_part() {
        let e = decode_frame("front", &encoded(9, 6, ImageFormat::Png), &camera(), Fit::Exact, false)
            .unwrap_err();
        assert_eq!(e.status, StatusCode::UNPROCESSABLE_ENTITY);
        assert!(
            e.message.contains("part `front`") && e.message.contains("9 × 6") && e.message.contains("8 × 6"),
            "{e}"
        );
        let e = decode_frame("front", b"not an image", &camera(), Fit::Exact, false).unwrap_err();
        assert_eq!(e.status, StatusCode::UNSUPPORTED_MEDIA_TYPE);
        let gif = b"GIF89a\x08\x00\x06\x00";
        let e = decode_frame("front", gif, &camera(), Fit::Exact, false).unwrap_err();
        assert!(e.message.contains("Gif"), "{e}");
        // A valid header over truncated data is a decode error, not a panic.
        let mut png = encoded(8, 6, ImageFormat::Png);
        png.truncate(png.len() / 2);
        let e = decode_frame("front", &png, &camera(), Fit::Exact, false).unwrap_err();
        assert_eq!(e.status, StatusCode::UNPROCESSABLE_ENTITY, "{e}");
    }

    #[test]
    fn compatibility_frames_are_resized_up_to_a_bound() {
        let frame = decode_frame(
            "image",
            &encoded(16, 12, ImageFormat::Jpeg),
            &camera(),
            Fit::Resize { max: 16 },
            false,
        )
        .unwrap();
        assert_eq!(frame.dimensions(), (8, 6));
        let e = decode_frame(
            "image",
            &encoded(17, 12, ImageFormat::Jpeg),
            &camera(),
            Fit::Resize { max: 16 },
            false,
        )
        .unwrap_err();
        assert!(e.message.contains("at most 16 × 16"), "{e}");
    }
}
