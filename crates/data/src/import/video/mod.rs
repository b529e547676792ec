//! Frames of MP4 video files, decoded without FFmpeg: AV1 (LeRobot's default codec) by rav1d,
//! H.264 by OpenH264. [`VideoFile::frames_at`] returns the frames shown at given times, as
//! LeRobot's loader picks them: the frame whose presentation time is nearest each query, within a
//! tolerance.

mod av1;
mod h264;
pub mod mp4;
mod yuv;

use std::fs::File;
use std::path::{Path, PathBuf};

use image::RgbImage;

use mp4::Track;

/// A codec this module decodes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Codec {
    Av1,
    H264,
}

impl Codec {
    /// The codec of an MP4 sample entry (`av01`, `avc1`, `avc3`), or an error naming it.
    pub fn of_entry(entry: &str) -> Result<Self, String> {
        match entry {
            "av01" => Ok(Codec::Av1),
            "avc1" | "avc3" => Ok(Codec::H264),
            other => {
                let name = match other {
                    "hvc1" | "hev1" => "HEVC",
                    "vp09" => "VP9",
                    "vp08" => "VP8",
                    "mp4v" => "MPEG-4 Part 2",
                    _ => "an unknown codec",
                };
                Err(format!("codec {name} (sample entry `{other}`); AV1 and H.264 are decoded"))
            }
        }
    }

    /// The codec LeRobot's `info.json` names (`video.codec`: `av1`, `h264`, ...), or an error
    /// naming it.
    pub fn of_name(name: &str) -> Result<Self, String> {
        match name {
            "av1" | "libsvtav1" | "libaom-av1" | "libdav1d" => Ok(Codec::Av1),
            "h264" | "libx264" | "avc1" => Ok(Codec::H264),
            other => Err(format!("codec {other}; AV1 and H.264 are decoded")),
        }
    }
}

#[derive(Debug, thiserror::Error)]
#[error("{}: {message}", path.display())]
pub struct VideoError {
    pub path: PathBuf,
    pub message: String,
}

/// An MP4 file's video track, ready to decode.
pub struct VideoFile {
    path: PathBuf,
    file: File,
    track: Track,
    codec: Codec,
    /// The sample indices (decode order) in presentation order, and their times in seconds,
    /// ascending: sorted once, for every [`Self::frames_at`] call on the file.
    shown: Vec<usize>,
    shown_times: Vec<f64>,
}

impl VideoFile {
    /// Opens `path` and reads its video track's sample table.
    pub fn open(path: &Path) -> Result<Self, VideoError> {
        let fail = |message: String| VideoError { path: path.to_owned(), message };
        let mut file = File::open(path).map_err(|e| fail(e.to_string()))?;
        let track = Track::read(&mut file).map_err(fail)?;
        let codec = Codec::of_entry(&track.entry).map_err(fail)?;
        if track.samples.is_empty() {
            return Err(fail("the video track has no samples (a fragmented MP4 is not read)".into()));
        }
        let mut shown: Vec<usize> = (0..track.samples.len()).collect();
        shown.sort_by_key(|&i| track.samples[i].time);
        let shown_times = shown.iter().map(|&i| track.seconds(track.samples[i].time)).collect();
        Ok(Self { path: path.to_owned(), file, track, codec, shown, shown_times })
    }

    pub fn codec(&self) -> Codec {
        self.codec
    }

    /// The presentation times of the track's frames, seconds, ascending.
    pub fn times(&self) -> &[f64] {
        &self.shown_times
    }

    /// The frames shown at `times` (seconds on the file's presentation time line): for each, the
    /// frame whose presentation time is nearest, which must be less than `tolerance` seconds away.
    /// Decoding starts at the last sync sample before the first frame needed and stops at the end
    /// of the group of pictures that holds the last.
    pub fn frames_at(&mut self, times: &[f64], tolerance: f64) -> Result<Vec<RgbImage>, VideoError> {
        let fail = |message: String| VideoError { path: self.path.clone(), message };
        let (shown, shown_times, samples) = (&self.shown, &self.shown_times, &self.track.samples);
        let mut wanted = Vec::with_capacity(times.len());
        for &t in times {
            let at = shown_times.partition_point(|&s| s < t);
            let nearest = [at.saturating_sub(1), at.min(shown.len() - 1)]
                .into_iter()
                .min_by(|&a, &b| (shown_times[a] - t).abs().total_cmp(&(shown_times[b] - t).abs()))
                .unwrap_or(0);
            let gap = (shown_times[nearest] - t).abs();
            // As LeRobot's loader: a frame strictly within the tolerance.
            if gap.is_nan() || gap >= tolerance {
                return Err(fail(format!(
                    "no frame within {tolerance} s of {t:.4} s (the nearest is at {:.4} s; the video spans {:.4}-{:.4} s)",
                    shown_times[nearest],
                    shown_times[0],
                    shown_times[shown.len() - 1]
                )));
            }
            wanted.push(shown[nearest]);
        }
        let (Some(&first), Some(&last)) = (wanted.iter().min(), wanted.iter().max()) else {
            return Ok(Vec::new());
        };
        let start = (0..=first).rev().find(|&i| samples[i].sync).unwrap_or(0);
        let end = (last + 1..samples.len()).find(|&i| samples[i].sync).unwrap_or(samples.len());
        // The decoders give pictures in presentation order: the k-th is the sample of the range
        // with the k-th presentation time.
        let mut order: Vec<usize> = (start..end).collect();
        order.sort_by_key(|&i| samples[i].time);
        let mut frames: Vec<Option<RgbImage>> = vec![None; wanted.len()];
        let colour = self.track.colour;
        let mut k = 0;
        let mut on_picture = |planes: yuv::Planes| -> Result<(), String> {
            let sample = *order.get(k).ok_or("the decoder gave more pictures than samples")?;
            k += 1;
            if wanted.contains(&sample) {
                let rgb = planes.to_rgb(colour);
                for (slot, _) in frames.iter_mut().zip(&wanted).filter(|(_, w)| **w == sample) {
                    *slot = Some(rgb.clone());
                }
            }
            Ok(())
        };
        let file = &mut self.file;
        let mut read = samples[start..end].iter().enumerate().map(|(i, sample)| {
            Track::read_sample(file, sample).map_err(|e| format!("sample {}: {e}", start + i))
        });
        let decoded = match self.codec {
            Codec::Av1 => av1::decode(&mut read, &mut on_picture),
            Codec::H264 => match self.track.config.as_deref() {
                Some(avcc) => h264::decode(avcc, &mut read, &mut on_picture),
                None => Err("an H.264 track without `avcC`".into()),
            },
        }
        .map_err(|e| fail(format!("samples {start}-{}: {e}", end - 1)))?;
        if decoded != end - start {
            return Err(fail(format!(
                "samples {start}-{} decoded to {decoded} pictures; expected {}",
                end - 1,
                end - start
            )));
        }
        frames
            .into_iter()
            .zip(times)
            .map(|(frame, t)| frame.ok_or_else(|| fail(format!("the frame at {t:.4} s was not decoded"))))
            .collect()
    }
}
