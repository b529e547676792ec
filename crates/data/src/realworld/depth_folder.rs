//! A folder of depth frames with poses, as a robot log provides them, and its conversion into a
//! dataset with occupancy labels (`data annotate-depth`).
//!
//! ```text
//! DIR/camera.json    the depth camera: a CameraSpec (JSON)
//! DIR/frames.jsonl   one frame per line: {"time": 0.0, "pose": [x, y, yaw],
//!                      "depth": "depth/000000.png", "rgb": "rgb/000000.png"}
//! ```
//!
//! Depth PNGs are 16-bit grey in millimetres along the optical axis, 0 = no return. `rgb` is
//! optional; without it the frame's picture is its depth in grey. Times strictly increase.

use std::path::{Path, PathBuf};

use image::{Rgb, RgbImage};
use serde::Deserialize;

use super::depth_occupancy::{DepthFrame, DepthImage, DepthOccupancyConfig, depth_to_occupancy};
use crate::camera::CameraSpec;
use crate::config::Validate;
use crate::dataset::{DatasetSpec, DatasetWriter, EpisodeRecord, Generator, Manifest, StepRecord, TaskKind};
use crate::grid::GridSpec;
use crate::pose::Pose2;
use crate::trajectory::Trajectory;

#[derive(Debug, thiserror::Error)]
pub enum DepthFolderError {
    #[error("{}: {message}", path.display())]
    File { path: PathBuf, message: String },
    #[error("{}: line {line}: {message}", path.display())]
    Line { path: PathBuf, line: usize, message: String },
    #[error(transparent)]
    Dataset(#[from] crate::dataset::DatasetError),
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct FrameLine {
    time: f64,
    pose: Pose2,
    depth: String,
    #[serde(default)]
    rgb: Option<String>,
}

/// One frame of a recording, loaded.
#[derive(Debug, Clone)]
pub struct RecordedFrame {
    pub time: f64,
    pub pose: Pose2,
    pub depth: DepthImage,
    pub rgb: Option<RgbImage>,
}

/// A loaded depth recording.
#[derive(Debug, Clone)]
pub struct DepthRecording {
    pub camera: CameraSpec,
    pub frames: Vec<RecordedFrame>,
}

fn file_error(path: &Path, message: impl Into<String>) -> DepthFolderError {
    DepthFolderError::File { path: path.to_owned(), message: message.into() }
}

/// Loads and checks a recording folder (format in the module docs).
pub fn read_depth_folder(dir: &Path) -> Result<DepthRecording, DepthFolderError> {
    let camera_path = dir.join("camera.json");
    let text = std::fs::read_to_string(&camera_path).map_err(|e| file_error(&camera_path, e.to_string()))?;
    let camera: CameraSpec = serde_json::from_str(&text)
        .map_err(|e| file_error(&camera_path, format!("malformed camera: {e}")))?;
    camera.validate().map_err(|e| file_error(&camera_path, e.to_string()))?;
    let list = dir.join("frames.jsonl");
    let text = std::fs::read_to_string(&list).map_err(|e| file_error(&list, e.to_string()))?;
    let mut frames: Vec<RecordedFrame> = Vec::new();
    for (i, line) in text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty()) {
        let err = |message: String| DepthFolderError::Line { path: list.clone(), line: i + 1, message };
        let f: FrameLine = serde_json::from_str(line).map_err(|e| err(format!("malformed frame: {e}")))?;
        if !f.time.is_finite() || !f.pose.is_finite() {
            return Err(err("time and pose must be finite".into()));
        }
        if frames.last().is_some_and(|p| f.time <= p.time) {
            return Err(err(format!("time {} does not increase", f.time)));
        }
        let depth_path = dir.join(&f.depth);
        let decoded = image::open(&depth_path).map_err(|e| err(format!("{}: {e}", depth_path.display())))?;
        let millimetres = decoded.to_luma16();
        if millimetres.dimensions() != (camera.width, camera.height) {
            return Err(err(format!(
                "{} is {:?}; the camera is {}x{}",
                f.depth,
                millimetres.dimensions(),
                camera.width,
                camera.height
            )));
        }
        let depth = DepthImage {
            width: camera.width,
            height: camera.height,
            depth: millimetres
                .pixels()
                .map(|p| if p.0[0] == 0 { 0.0 } else { f32::from(p.0[0]) / 1000.0 })
                .collect(),
        };
        let rgb = match &f.rgb {
            Some(name) => {
                let rgb = image::open(dir.join(name)).map_err(|e| err(format!("{name}: {e}")))?.into_rgb8();
                if rgb.dimensions() != (camera.width, camera.height) {
                    return Err(err(format!(
                        "{name} is {:?}; the camera is {}x{}",
                        rgb.dimensions(),
                        camera.width,
                        camera.height
                    )));
                }
                Some(rgb)
            }
            None => None,
        };
        frames.push(RecordedFrame { time: f.time, pose: f.pose, depth, rgb });
    }
    if frames.is_empty() {
        return Err(file_error(&list, "has no frames"));
    }
    Ok(DepthRecording { camera, frames })
}

/// How a recording becomes a dataset episode.
#[derive(Debug, Clone)]
pub struct AnnotateOptions {
    pub grid: GridSpec,
    pub depth: DepthOccupancyConfig,
    /// Fuse each frame with the first frame at least this many seconds later, if any.
    pub fuse_after: Option<f64>,
    pub task: TaskKind,
    pub instruction: String,
    pub waypoints: usize,
    pub spacing: f64,
}

/// Depth shown in grey: near is bright, 8 m and no return are black.
fn depth_picture(depth: &DepthImage) -> RgbImage {
    RgbImage::from_fn(depth.width, depth.height, |u, v| {
        let d = depth.depth[(v * depth.width + u) as usize];
        let g = if d > 0.0 && d.is_finite() { (255.0 * (1.0 - (d / 8.0).min(1.0))) as u8 } else { 0 };
        Rgb([g, g, g])
    })
}

/// Labels every frame of `recording` and writes them as a one-episode dataset at `out`.
pub fn annotate_recording(
    recording: &DepthRecording,
    options: &AnnotateOptions,
    out: &Path,
) -> Result<Manifest, DepthFolderError> {
    let spec = DatasetSpec {
        generator: Generator { name: "span-nav data annotate-depth".into(), seed: options.depth.seed },
        grid: options.grid,
        cameras: vec![recording.camera.clone()],
        trajectory_waypoints: options.waypoints,
        splits: vec!["train".into()],
        samples_per_shard: 4096,
    };
    let mut writer = DatasetWriter::create(out, spec)?;
    let frames = &recording.frames;
    let poses: Vec<Pose2> = frames.iter().map(|f| f.pose).collect();
    let id = "depth-000";
    let mut steps = Vec::with_capacity(frames.len());
    for (k, frame) in frames.iter().enumerate() {
        let mut inputs =
            vec![DepthFrame { image: &frame.depth, camera: &recording.camera, pose: frame.pose }];
        if let Some(after) = options.fuse_after
            && let Some(later) = frames[k + 1..].iter().find(|f| f.time - frame.time >= after)
        {
            inputs.push(DepthFrame { image: &later.depth, camera: &recording.camera, pose: later.pose });
        }
        let labels = depth_to_occupancy(&inputs, &options.grid, &options.depth)
            .map_err(|e| file_error(out, format!("frame {k} (t = {} s): {e}", frame.time)))?;
        let picture = frame.rgb.clone().unwrap_or_else(|| depth_picture(&frame.depth));
        let path = writer.write_frame(id, k, 0, &picture)?;
        // The recording's 0 (no return) is the dataset's "no surface".
        let metres: Vec<f32> =
            frame.depth.depth.iter().map(|&d| if d > 0.0 { d } else { f32::INFINITY }).collect();
        let depth = writer.write_depth(id, k, 0, &metres)?;
        let occupancy = writer.add_occupancy(&labels.occupied)?;
        let trajectory =
            Trajectory::from_world_path(&frame.pose, &poses[k..], options.spacing, options.waypoints)
                .map_err(|e| file_error(out, format!("frame {k}: {e}")))?;
        steps.push(StepRecord {
            time: frame.time - frames[0].time,
            pose: frame.pose,
            frames: vec![path],
            depth: vec![depth],
            trajectory,
            occupancy: Some(occupancy),
            pedestrians: Vec::new(),
        });
    }
    let goal = poses.last().map(|p| [p.x, p.y]);
    writer.add_episode(&EpisodeRecord {
        episode_id: id.into(),
        scene_id: "recording".into(),
        split: "train".into(),
        task: options.task,
        instruction: options.instruction.clone(),
        goal,
        steps,
    })?;
    Ok(writer.finish()?)
}
