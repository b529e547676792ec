//! Video preprocessing exactly as transformers 5.27's `Qwen3VLVideoProcessor`: frames sampled
//! at the config's `fps`, one `smart_resize` for the whole clip (its pixel budget counts every
//! frame), the image path's resize, normalisation and patches, the last frame repeated up to a
//! multiple of `temporal_patch_size`, and one timestamp (seconds) per temporal patch for the
//! prompt's `<t seconds>` text.

use std::path::Path;

use image::RgbImage;

use super::error::{InputError, LoadError};
use super::preprocess::{FrameSampling, PixelValues, VisionPreprocess, check_aspect, read_video_config};
use super::resize::resize_bicubic_antialias;

/// A decoded clip: every frame, RGB, all of one size, played at `fps` frames per second.
#[derive(Debug, Clone, PartialEq)]
pub struct Video {
    pub frames: Vec<RgbImage>,
    pub fps: f64,
}

/// One preprocessed video: its patches and, per temporal patch, the mean time of its frames.
#[derive(Debug, Clone, PartialEq)]
pub struct ProcessedVideo {
    pub pixel_values: PixelValues,
    /// Indices into [`Video::frames`] of the frames used, in order.
    pub frame_indices: Vec<usize>,
    /// Seconds, one per temporal patch (`grid t`).
    pub timestamps: Vec<f64>,
}

/// Qwen3-VL's video processor.
#[derive(Debug, Clone, PartialEq)]
pub struct VideoProcessor {
    pub config: VisionPreprocess,
    pub sampling: FrameSampling,
}

/// numpy's `linspace(0, last, count).round()` (round half to even), as indices.
fn linspace_indices(last: usize, count: usize) -> Vec<usize> {
    if count == 1 {
        return vec![0];
    }
    let step = last as f64 / (count - 1) as f64;
    (0..count)
        .map(|i| if i + 1 == count { last } else { (i as f64 * step).round_ties_even() as usize })
        .collect()
}

/// transformers' video `smart_resize`: frames smaller than `factor` are first scaled up, and
/// the pixel budget applies to `t̄ · h̄ · w̄` with `t̄` the frame count rounded up to a multiple
/// of `temporal`.
pub fn video_smart_resize(
    frames: usize,
    height: usize,
    width: usize,
    temporal: usize,
    factor: usize,
    min_pixels: u64,
    max_pixels: u64,
) -> Result<(usize, usize), InputError> {
    if frames < temporal {
        return Err(InputError::video(format!(
            "a video needs at least temporal_patch_size = {temporal} frames, found {frames}"
        )));
    }
    if height == 0 || width == 0 {
        return Err(InputError::video(format!("video frames of {height}×{width} pixels are empty")));
    }
    let (mut height, mut width) = (height, width);
    if height < factor || width < factor {
        let scale = (factor as f64 / height as f64).max(factor as f64 / width as f64);
        height = (height as f64 * scale) as usize;
        width = (width as f64 * scale) as usize;
    }
    check_aspect(height, width)?;
    let (h, w, f) = (height as f64, width as f64, factor as f64);
    let mut h_bar = (h / f).round_ties_even() as usize * factor;
    let mut w_bar = (w / f).round_ties_even() as usize * factor;
    let t_bar = frames.div_ceil(temporal) * temporal;
    let volume = (t_bar * h_bar * w_bar) as u64;
    if volume > max_pixels {
        let beta = ((t_bar * height * width) as f64 / max_pixels as f64).sqrt();
        h_bar = factor.max((h / beta / f).floor() as usize * factor);
        w_bar = factor.max((w / beta / f).floor() as usize * factor);
    } else if volume < min_pixels {
        let beta = (min_pixels as f64 / (t_bar * height * width) as f64).sqrt();
        h_bar = (h * beta / f).ceil() as usize * factor;
        w_bar = (w * beta / f).ceil() as usize * factor;
    }
    Ok((h_bar, w_bar))
}

impl VideoProcessor {
    /// Reads an HF `video_preprocessor_config.json`.
    pub fn from_file(path: &Path) -> Result<Self, LoadError> {
        let (config, sampling) = read_video_config(path)?;
        Ok(Self { config, sampling })
    }

    /// The frames `Qwen3VLVideoProcessor.sample_frames` keeps of `total` frames played at
    /// `fps`: `total / fps · sampling.fps` of them (truncated), at least `min_frames`, at most
    /// `max_frames` and `total`, evenly spread.
    pub fn sample_frames(&self, total: usize, fps: f64) -> Vec<usize> {
        if !self.sampling.enabled {
            return (0..total).collect();
        }
        let s = &self.sampling;
        let wanted = (total as f64 / fps * s.fps) as usize;
        let count = wanted.max(s.min_frames).min(s.max_frames).min(total);
        if count == 0 { Vec::new() } else { linspace_indices(total - 1, count) }
    }

    /// The seconds of each temporal patch: frame times `index / fps`, the last frame repeated
    /// up to a multiple of `temporal_patch_size`, the mean of each group's first and last.
    pub fn timestamps(&self, frame_indices: &[usize], fps: f64) -> Vec<f64> {
        let tp = self.config.temporal_patch_size;
        let mut times: Vec<f64> = frame_indices.iter().map(|&i| i as f64 / fps).collect();
        if let Some(&last) = times.last() {
            times.resize(times.len().div_ceil(tp) * tp, last);
        }
        times.chunks(tp).map(|g| (g[0] + g[tp - 1]) / 2.0).collect()
    }

    /// Samples, resizes, normalises and patchifies one clip: `pixel_values [t·h·w, C·T·P·P]`
    /// with grid `[t, h, w]`.
    pub fn preprocess(&self, video: &Video) -> Result<ProcessedVideo, InputError> {
        if !(video.fps.is_finite() && video.fps > 0.0) {
            return Err(InputError::video(format!("video fps must be positive, found {}", video.fps)));
        }
        let first = video.frames.first().ok_or_else(|| InputError::video("a video has no frames"))?;
        let (w, h) = first.dimensions();
        if let Some(i) = video.frames.iter().position(|f| f.dimensions() != (w, h)) {
            return Err(InputError::video(format!(
                "video frame {i} is {}×{}, frame 0 is {h}×{w}: all frames must be of one size",
                video.frames[i].height(),
                video.frames[i].width()
            )));
        }
        let indices = self.sample_frames(video.frames.len(), video.fps);
        let c = &self.config;
        let (rh, rw) = video_smart_resize(
            indices.len(),
            h as usize,
            w as usize,
            c.temporal_patch_size,
            c.factor(),
            c.min_pixels,
            c.max_pixels,
        )?;
        let resized: Vec<RgbImage> = indices
            .iter()
            .map(|&i| resize_bicubic_antialias(&video.frames[i], rh as u32, rw as u32))
            .collect();
        let mut frames: Vec<&RgbImage> = resized.iter().collect();
        let padded = frames.len().div_ceil(c.temporal_patch_size) * c.temporal_patch_size;
        frames.resize(padded, frames[frames.len() - 1]);
        let (values, grid) = c.patchify(&frames);
        let mut pixel_values = PixelValues { values: Vec::new(), cols: c.patch_len(), grids: Vec::new() };
        pixel_values.append(values, grid);
        let timestamps = self.timestamps(&indices, video.fps);
        Ok(ProcessedVideo { pixel_values, frame_indices: indices, timestamps })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn linspace_rounds_half_to_even_and_ends_on_the_last_frame() {
        assert_eq!(linspace_indices(9, 5), [0, 2, 4, 7, 9]);
        assert_eq!(linspace_indices(4, 3), [0, 2, 4]);
        assert_eq!(linspace_indices(3, 3), [0, 2, 3]); // 1.5 -> 2
        assert_eq!(linspace_indices(5, 3), [0, 2, 5]); // 2.5 -> 2
        assert_eq!(linspace_indices(7, 1), [0]);
    }

    #[test]
    fn small_frames_are_scaled_up_before_the_budget() {
        // 10×40 with factor 32: ×3.2 to 32×128, then the budget of 4 frames.
        assert_eq!(video_smart_resize(4, 10, 40, 2, 32, 4096, 1 << 30).unwrap(), (32, 128));
        assert!(video_smart_resize(1, 64, 64, 2, 32, 0, 1 << 30).is_err());
    }
}
