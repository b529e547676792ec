//! Image preprocessing exactly as transformers 5.27's Qwen3-VL image processor
//! (`Qwen2VLImageProcessor`, the torchvision backend that `AutoImageProcessor` picks):
//! `smart_resize` to multiples of `patch_size · merge_size` within the pixel budget, antialiased
//! bicubic resize in 8 bits ([`super::resize`]), rescale and normalise (fused, in f32), and
//! patchify into `pixel_values [N, C·T·P·P]` with `grid_thw`. [`super::video`] reuses the
//! config, the normalisation and the patch layout for video frames.

use std::path::Path;

use burn::prelude::*;
use image::RgbImage;
use serde::Deserialize;
use serde::de::IgnoredAny;

use super::error::{InputError, LoadError};
use super::model::Visual;
use super::resize::resize_bicubic_antialias;

/// The settings shared by the image and the video processor (`preprocessor_config.json`,
/// `video_preprocessor_config.json`).
#[derive(Debug, Clone, PartialEq)]
pub struct VisionPreprocess {
    /// Pixel budget of the resized image, or of all frames together for a video
    /// (`size.shortest_edge` / `size.longest_edge`; `min_pixels` / `max_pixels` override).
    pub min_pixels: u64,
    pub max_pixels: u64,
    pub patch_size: usize,
    pub temporal_patch_size: usize,
    pub merge_size: usize,
    pub rescale_factor: f64,
    /// Per RGB channel, in units of the rescaled (0..=1) values.
    pub image_mean: [f64; 3],
    pub image_std: [f64; 3],
}

/// Frame sampling of the video processor.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameSampling {
    /// Sample frames (`do_sample_frames`); otherwise every frame is used.
    pub enabled: bool,
    /// Frames per second to sample.
    pub fps: f64,
    pub min_frames: usize,
    pub max_frames: usize,
}

/// `size` as HF writes it: pixel counts, despite the names.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct Size {
    shortest_edge: u64,
    longest_edge: u64,
}

/// Every key transformers writes into these files; the ones that do not change the arithmetic
/// are read and ignored, values the port does not implement are errors.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawConfig {
    size: Option<Size>,
    min_pixels: Option<u64>,
    max_pixels: Option<u64>,
    patch_size: Option<usize>,
    temporal_patch_size: Option<usize>,
    merge_size: Option<usize>,
    rescale_factor: Option<f64>,
    image_mean: Option<Vec<f64>>,
    image_std: Option<Vec<f64>>,
    do_resize: Option<bool>,
    do_rescale: Option<bool>,
    do_normalize: Option<bool>,
    resample: Option<u32>,
    // Video processor.
    fps: Option<f64>,
    num_frames: Option<usize>,
    min_frames: Option<usize>,
    max_frames: Option<usize>,
    do_sample_frames: Option<bool>,
    cap_pixels_per_frame: Option<bool>,
    // Inputs here are RGB already; the rest is bookkeeping.
    #[serde(rename = "do_convert_rgb")]
    _do_convert_rgb: Option<IgnoredAny>,
    #[serde(rename = "processor_class")]
    _processor_class: Option<IgnoredAny>,
    #[serde(rename = "image_processor_type")]
    _image_processor_type: Option<IgnoredAny>,
    #[serde(rename = "video_processor_type")]
    _video_processor_type: Option<IgnoredAny>,
    #[serde(rename = "return_metadata")]
    _return_metadata: Option<IgnoredAny>,
    #[serde(rename = "max_video_tokens")]
    _max_video_tokens: Option<IgnoredAny>,
}

/// Which processor a file configures: the class defaults for absent keys differ.
#[derive(Clone, Copy, PartialEq)]
enum Kind {
    Image,
    Video,
}

fn read_config(path: &Path, kind: Kind) -> Result<(VisionPreprocess, FrameSampling), LoadError> {
    let bytes = std::fs::read(path).map_err(|e| LoadError::io(path, e))?;
    let raw: RawConfig =
        serde_json::from_slice(&bytes).map_err(|e| LoadError::config(path, e.to_string()))?;
    let bad = |message: String| LoadError::config(path, message);
    for (key, value) in
        [("do_resize", raw.do_resize), ("do_rescale", raw.do_rescale), ("do_normalize", raw.do_normalize)]
    {
        if value == Some(false) {
            return Err(bad(format!("`{key}: false` is not supported (only the default, true)")));
        }
    }
    if let Some(r) = raw.resample.filter(|&r| r != 3) {
        return Err(bad(format!("`resample: {r}` is not supported (only 3, bicubic)")));
    }
    if raw.cap_pixels_per_frame == Some(true) {
        return Err(bad("`cap_pixels_per_frame: true` is not supported (only false, the default)".into()));
    }
    if raw.num_frames.is_some() {
        return Err(bad("`num_frames` is not supported: frames are sampled by `fps`".into()));
    }
    // The class defaults: Qwen2VLImageProcessor for images, Qwen3VLVideoProcessor for videos.
    let (min, max, patch, mean, std) = match kind {
        Kind::Image => (56 * 56, 28 * 28 * 1280, 14, OPENAI_CLIP_MEAN, OPENAI_CLIP_STD),
        Kind::Video => (128 * 32 * 32, 32 * 32 * 768, 16, [0.5; 3], [0.5; 3]),
    };
    let (mut min_pixels, mut max_pixels) = raw.size.map_or((min, max), |s| (s.shortest_edge, s.longest_edge));
    min_pixels = raw.min_pixels.unwrap_or(min_pixels);
    max_pixels = raw.max_pixels.unwrap_or(max_pixels);
    let channels = |key: &str, v: Option<Vec<f64>>, default: [f64; 3]| -> Result<[f64; 3], LoadError> {
        match v {
            None => Ok(default),
            Some(v) => <[f64; 3]>::try_from(v.as_slice())
                .map_err(|_| bad(format!("`{key}`: expected 3 values (R, G, B), found {}", v.len()))),
        }
    };
    let config = VisionPreprocess {
        min_pixels,
        max_pixels,
        patch_size: raw.patch_size.unwrap_or(patch),
        temporal_patch_size: raw.temporal_patch_size.unwrap_or(2),
        merge_size: raw.merge_size.unwrap_or(2),
        rescale_factor: raw.rescale_factor.unwrap_or(1.0 / 255.0),
        image_mean: channels("image_mean", raw.image_mean, mean)?,
        image_std: channels("image_std", raw.image_std, std)?,
    };
    for (key, value) in [
        ("patch_size", config.patch_size),
        ("temporal_patch_size", config.temporal_patch_size),
        ("merge_size", config.merge_size),
    ] {
        if value == 0 {
            return Err(bad(format!("`{key}` must be at least 1")));
        }
    }
    if config.max_pixels == 0 || config.min_pixels > config.max_pixels {
        return Err(bad(format!(
            "`size`: expected 0 <= shortest_edge <= longest_edge and longest_edge > 0, found {} and {}",
            config.min_pixels, config.max_pixels
        )));
    }
    let positive = |v: f64| v.is_finite() && v > 0.0;
    if !positive(config.rescale_factor) || !config.image_std.iter().all(|&s| positive(s.abs())) {
        return Err(
            bad("`rescale_factor` must be positive and `image_std` non-zero (finite numbers)".into()),
        );
    }
    let sampling = FrameSampling {
        enabled: raw.do_sample_frames.unwrap_or(true),
        fps: raw.fps.unwrap_or(2.0),
        min_frames: raw.min_frames.unwrap_or(4),
        max_frames: raw.max_frames.unwrap_or(768),
    };
    if kind == Kind::Video && !(positive(sampling.fps) && sampling.min_frames <= sampling.max_frames) {
        return Err(bad("expected `fps` > 0 and `min_frames` <= `max_frames`".into()));
    }
    Ok((config, sampling))
}

const OPENAI_CLIP_MEAN: [f64; 3] = [0.48145466, 0.4578275, 0.40821073];
const OPENAI_CLIP_STD: [f64; 3] = [0.26862954, 0.26130258, 0.27577711];

pub(super) fn read_video_config(path: &Path) -> Result<(VisionPreprocess, FrameSampling), LoadError> {
    read_config(path, Kind::Video)
}

/// transformers' `smart_resize` for images: `(height, width)` rounded to multiples of
/// `factor` (Python's round half to even), then scaled into `[min_pixels, max_pixels]` keeping
/// the aspect ratio as closely as possible.
pub fn smart_resize(
    height: usize,
    width: usize,
    factor: usize,
    min_pixels: u64,
    max_pixels: u64,
) -> Result<(usize, usize), InputError> {
    check_aspect(height, width)?;
    let (h, w, f) = (height as f64, width as f64, factor as f64);
    let mut h_bar = (h / f).round_ties_even() as usize * factor;
    let mut w_bar = (w / f).round_ties_even() as usize * factor;
    if (h_bar * w_bar) as u64 > max_pixels {
        let beta = ((height * width) as f64 / max_pixels as f64).sqrt();
        h_bar = factor.max((h / beta / f).floor() as usize * factor);
        w_bar = factor.max((w / beta / f).floor() as usize * factor);
    } else if ((h_bar * w_bar) as u64) < min_pixels {
        let beta = (min_pixels as f64 / (height * width) as f64).sqrt();
        h_bar = (h * beta / f).ceil() as usize * factor;
        w_bar = (w * beta / f).ceil() as usize * factor;
    }
    if h_bar == 0 || w_bar == 0 {
        return Err(InputError::image(format!(
            "a {height}×{width} image resizes to {h_bar}×{w_bar}: raise min_pixels"
        )));
    }
    Ok((h_bar, w_bar))
}

/// Sizes must be non-zero with an aspect ratio of at most 200, as transformers requires.
pub(super) fn check_aspect(height: usize, width: usize) -> Result<(), InputError> {
    if height == 0 || width == 0 {
        return Err(InputError::image(format!("an image of {height}×{width} pixels is empty")));
    }
    let ratio = height.max(width) as f64 / height.min(width) as f64;
    if ratio > 200.0 {
        return Err(InputError::image(format!(
            "absolute aspect ratio must be smaller than 200, got {ratio} ({height}×{width})"
        )));
    }
    Ok(())
}

/// Patches of images or videos: `values [rows, cols]` row-major, with one grid per image or
/// video.
#[derive(Debug, Clone, PartialEq)]
pub struct PixelValues {
    pub values: Vec<f32>,
    /// `C · temporal_patch_size · patch_size²`.
    pub cols: usize,
    /// `[t, h, w]` in patches, one per image / video, in order; rows = Σ t·h·w.
    pub grids: Vec<[usize; 3]>,
}

impl PixelValues {
    pub fn rows(&self) -> usize {
        self.values.len() / self.cols.max(1)
    }

    /// The model's input: `pixel_values [rows, cols]` on `device` with the grids.
    pub fn to_visual(&self, device: &Device) -> Visual {
        let data = TensorData::new(self.values.clone(), [self.rows(), self.cols]);
        Visual { pixel_values: Tensor::from_data(data, device), grids: self.grids.clone() }
    }

    pub(super) fn append(&mut self, values: Vec<f32>, grid: [usize; 3]) {
        self.values.extend(values);
        self.grids.push(grid);
    }
}

impl VisionPreprocess {
    /// Normalises `frames` (resized, all of one size, a multiple of `temporal_patch_size` of
    /// them) and cuts them into patches: rows in (t, block row, block column, row in block,
    /// column in block) order, so the `merge_size²` patches of a merge window are consecutive;
    /// columns in (channel, frame, y, x) order. Returns the values and `[t, h, w]`.
    pub(super) fn patchify(&self, frames: &[&RgbImage]) -> (Vec<f32>, [usize; 3]) {
        let (p, m, tp) = (self.patch_size, self.merge_size, self.temporal_patch_size);
        let (width, height) = frames[0].dimensions();
        let (gt, gh, gw) = (frames.len() / tp, height as usize / p, width as usize / p);
        // transformers fuses rescale and normalise: (x - mean / r) / (std / r), all in f32.
        let scale = (1.0 / self.rescale_factor) as f32;
        let mean = self.image_mean.map(|v| v as f32 * scale);
        let std = self.image_std.map(|v| v as f32 * scale);
        let mut values = Vec::with_capacity(gt * gh * gw * 3 * tp * p * p);
        for t in 0..gt {
            for by in 0..gh / m {
                for bx in 0..gw / m {
                    for my in 0..m {
                        for mx in 0..m {
                            let (y0, x0) = ((by * m + my) * p, (bx * m + mx) * p);
                            for c in 0..3 {
                                for frame in &frames[t * tp..(t + 1) * tp] {
                                    for y in y0..y0 + p {
                                        for x in x0..x0 + p {
                                            let v = f32::from(frame.get_pixel(x as u32, y as u32)[c]);
                                            values.push((v - mean[c]) / std[c]);
                                        }
                                    }
                                }
                            }
                        }
                    }
                }
            }
        }
        (values, [gt, gh, gw])
    }

    /// `C · temporal_patch_size · patch_size²`.
    pub fn patch_len(&self) -> usize {
        3 * self.temporal_patch_size * self.patch_size * self.patch_size
    }

    /// The resize factor, `patch_size · merge_size`.
    pub fn factor(&self) -> usize {
        self.patch_size * self.merge_size
    }
}

/// Qwen3-VL's image processor.
#[derive(Debug, Clone, PartialEq)]
pub struct ImageProcessor {
    pub config: VisionPreprocess,
}

impl ImageProcessor {
    /// Reads an HF `preprocessor_config.json`.
    pub fn from_file(path: &Path) -> Result<Self, LoadError> {
        Ok(Self { config: read_config(path, Kind::Image)?.0 })
    }

    /// The resized `(height, width)` of a `height × width` image.
    pub fn resized_size(&self, height: usize, width: usize) -> Result<(usize, usize), InputError> {
        let c = &self.config;
        smart_resize(height, width, c.factor(), c.min_pixels, c.max_pixels)
    }

    /// `pixel_values [Σ h·w, C·T·P·P]` and one `[1, h, w]` grid per image; a single image is
    /// repeated over the `temporal_patch_size` frames of its patches.
    pub fn preprocess(&self, images: &[RgbImage]) -> Result<PixelValues, InputError> {
        let mut out = PixelValues { values: Vec::new(), cols: self.config.patch_len(), grids: Vec::new() };
        for (i, image) in images.iter().enumerate() {
            let (w, h) = image.dimensions();
            let (rh, rw) = self
                .resized_size(h as usize, w as usize)
                .map_err(|e| InputError::image(format!("image {i}: {e}")))?;
            let resized = resize_bicubic_antialias(image, rh as u32, rw as u32);
            let frames = vec![&resized; self.config.temporal_patch_size];
            let (values, grid) = self.config.patchify(&frames);
            out.append(values, grid);
        }
        Ok(out)
    }
}
