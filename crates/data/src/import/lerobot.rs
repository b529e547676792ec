//! `data import lerobot SRC --out DIR --config mapping.toml`: a generic LeRobot dataset (format
//! v2.0, v2.1 or v3.0), its features mapped onto a navigation dataset by a small TOML mapping.
//!
//! ```text
//! SRC/meta/info.json        codebase_version, fps, features, chunks_size, data_path (a template:
//!                           v2.x "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet",
//!                           v3.0 "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet")
//! SRC/meta/episodes.jsonl   v2.x: {"episode_index": 0, "tasks": ["Go to the kitchen."], "length": 120}
//! SRC/meta/episodes/*/*.parquet  v3.0: episode_index, tasks, length, data/chunk_index, data/file_index
//! SRC/data/...parquet       one row per frame: the features, timestamp, frame_index, episode_index, ...
//! SRC/videos/...mp4         a video feature's frames (video_path: v2.x one file per episode,
//!                           "videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4";
//!                           v3.0 many episodes to a file, each from its episode table's
//!                           videos/{key}/from_timestamp on)
//! ```
//!
//! The mapping ([`LeRobotMapping`]) names the camera (an `image` feature: PNG or JPEG bytes in the
//! table, as LeRobot writes them; or a `video` feature: AV1 or H.264 in MP4, decoded by
//! [`video`](super::video), each row's frame the one shown at its `timestamp` as LeRobot's loader
//! picks it), the pose (a float feature: `[x, y, yaw]`, `[x, y, z, qx, qy,
//! qz, qw]` or a row-major `[4, 4]` robot-to-world matrix, REP-103), the camera's intrinsics
//! (a field of view) and mount; the instruction is the episode's task. What is derived: the
//! labels, resampled from the poses that follow each frame as the generator's are; frames resized
//! to the configured camera. The mapping may name a depth feature (float metres `[H, W]`, or an
//! `image` feature of 16-bit PNGs, millimetres by default) seen with the camera: then each step
//! gets its depth and occupancy labels through the paper's real-world pipeline
//! ([`depth_to_occupancy`](crate::realworld::depth_to_occupancy)), and is annotated. What is lost:
//! every other feature. A video of another codec is an error naming the feature and the codec.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::table::{Table, TableError};
use super::video::{Codec, VideoError, VideoFile};
use super::{
    DepthLabels, ImportSummary, SourceStep, Splits, StepError, StepOutput, VlnWalk, add_vln_episodes,
    read_episode_lines, resized_camera, validate_output, write_steps,
};
use crate::camera::{CameraMount, CameraSpec};
use crate::config::{Invalid, Validate, require_positive_all};
use crate::dataset::{DatasetError, DatasetSpec, DatasetWriter, Generator};
use crate::grid::GridSpec;
use crate::pose::Pose2;
use crate::realworld::{DepthImage, DepthOccupancyConfig};

/// How a pose feature lays out the robot's pose.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PoseFormat {
    /// `[x, y, yaw]`: metres, radians counter-clockwise.
    XYaw,
    /// `[x, y, z, qx, qy, qz, qw]`: metres and a unit quaternion (robot to world).
    XyzQuaternion,
    /// A row-major `[4, 4]` robot-to-world transform.
    Matrix4,
}

impl PoseFormat {
    fn len(self) -> usize {
        match self {
            PoseFormat::XYaw => 3,
            PoseFormat::XyzQuaternion => 7,
            PoseFormat::Matrix4 => 16,
        }
    }

    /// The planar pose of `values` (`self.len()` of them), or why they are not one.
    pub fn pose(self, v: &[f64]) -> Result<Pose2, String> {
        Ok(match self {
            PoseFormat::XYaw => Pose2 { x: v[0], y: v[1], yaw: v[2] },
            PoseFormat::XyzQuaternion => {
                let (qx, qy, qz, qw) = (v[3], v[4], v[5], v[6]);
                let norm = (qx * qx + qy * qy + qz * qz + qw * qw).sqrt();
                if (norm - 1.0).abs() > 1e-3 {
                    return Err(format!("the quaternion's norm is {norm:.4}; expected 1"));
                }
                let yaw = (2.0 * (qw * qz + qx * qy)).atan2(1.0 - 2.0 * (qy * qy + qz * qz));
                Pose2 { x: v[0], y: v[1], yaw }
            }
            PoseFormat::Matrix4 => Pose2 { x: v[3], y: v[7], yaw: v[4].atan2(v[0]) },
        })
    }
}

/// The mapping of a LeRobot dataset onto a navigation dataset (`--config`, TOML).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LeRobotMapping {
    /// The camera's `image` feature.
    pub camera: String,
    /// The pose's float feature and its layout; `pose_offset` values are skipped first (a state
    /// vector that holds more than the pose).
    pub pose: String,
    pub pose_format: PoseFormat,
    pub pose_offset: usize,
    /// The source camera's horizontal field of view (degrees), height above the floor (metres)
    /// and downward pitch (degrees).
    pub hfov_degrees: f64,
    pub camera_height: f64,
    pub camera_pitch_degrees: f64,
    /// The dataset's frame size; frames are resized to it.
    pub width: u32,
    pub height: u32,
    /// `M` waypoints per trajectory, `spacing` metres apart.
    pub waypoints: usize,
    pub spacing: f64,
    /// The scene every episode belongs to (LeRobot has none); the source directory's name by
    /// default.
    pub scene: Option<String>,
    /// The split of every episode.
    pub split: String,
    /// A depth feature seen with the camera (the same size and field of view): a float feature
    /// of `[H, W]` values, or an `image` feature of 16-bit grey PNGs. Without one, no step has
    /// an occupancy label.
    pub depth: Option<String>,
    /// Metres per stored depth value: 1 for a float feature and 0.001 (millimetres) for PNGs when
    /// not given. 0 and non-finite values are no return.
    pub depth_scale: Option<f64>,
    /// The occupancy grid the labels are made on (a training config's `vqvae.model` must match).
    pub grid: GridSpec,
    /// The depth-to-occupancy pipeline's parameters.
    pub occupancy: DepthOccupancyConfig,
}

impl Default for LeRobotMapping {
    fn default() -> Self {
        Self {
            camera: "observation.images.front".into(),
            pose: "observation.state".into(),
            pose_format: PoseFormat::XYaw,
            pose_offset: 0,
            hfov_degrees: 90.0,
            camera_height: 0.5,
            camera_pitch_degrees: 0.0,
            width: 128,
            height: 96,
            waypoints: 8,
            spacing: 0.25,
            scene: None,
            split: "train".into(),
            depth: None,
            depth_scale: None,
            grid: GridSpec::default(),
            occupancy: DepthOccupancyConfig::default(),
        }
    }
}

impl LeRobotMapping {
    fn mount(&self) -> CameraMount {
        CameraMount {
            z: self.camera_height,
            pitch: self.camera_pitch_degrees.to_radians(),
            ..CameraMount::default()
        }
    }
}

impl Validate for LeRobotMapping {
    fn validate(&self) -> Result<(), Invalid> {
        require_positive_all(&[
            ("hfov_degrees", self.hfov_degrees),
            ("camera_height", self.camera_height),
            ("spacing", self.spacing),
            ("depth_scale", self.depth_scale.unwrap_or(1.0)),
        ])?;
        if !(-90.0..90.0).contains(&self.camera_pitch_degrees) {
            return Err(Invalid::new(
                "camera_pitch_degrees",
                format!("expected within (-90, 90), got {}", self.camera_pitch_degrees),
            ));
        }
        validate_output(self.hfov_degrees, [self.width, self.height], self.waypoints, &self.grid)
    }
}

#[derive(Debug, thiserror::Error)]
pub enum LeRobotError {
    #[error("{}: {message}", path.display())]
    File { path: PathBuf, message: String },
    /// A bad episode: the message names the file, and the row and column where there is one.
    #[error("episode {episode}: {message}")]
    Episode { episode: i64, message: String },
    #[error(transparent)]
    Dataset(#[from] DatasetError),
}

/// `meta/info.json`: the parts read.
#[derive(Debug, Deserialize)]
struct Info {
    codebase_version: String,
    features: BTreeMap<String, Feature>,
    #[serde(default = "default_chunk")]
    chunks_size: i64,
    data_path: String,
    #[serde(default)]
    video_path: Option<String>,
}

/// How far a frame's presentation time may be from its row's `timestamp` (seconds): LeRobot's
/// default `tolerance_s`.
pub const VIDEO_TOLERANCE_S: f64 = 1e-4;

fn default_chunk() -> i64 {
    1000
}

#[derive(Debug, Deserialize)]
struct Feature {
    dtype: String,
    #[serde(default)]
    shape: Vec<usize>,
    /// The rest: a video feature's `info` (or v3.0's `video_info`) names its codec.
    #[serde(flatten)]
    extra: BTreeMap<String, serde_json::Value>,
}

/// One episode to read: its tasks and where its rows are.
struct EpisodeRef {
    episode: i64,
    tasks: Vec<String>,
    length: usize,
    /// The table holding its rows, relative to the dataset.
    table: String,
    /// The camera's video file, relative to the dataset, and the episode's first time in it
    /// (seconds), when the camera is a video feature.
    video: Option<(String, f64)>,
}

/// The episodes of a v2.x dataset: `meta/episodes.jsonl`, a table each.
fn episodes_v2(src: &Path, info: &Info, video_key: Option<&str>) -> Result<Vec<EpisodeRef>, LeRobotError> {
    let path = src.join("meta").join("episodes.jsonl");
    let lines =
        read_episode_lines(&path).map_err(|message| LeRobotError::File { path: path.clone(), message })?;
    let mut out = Vec::new();
    for line in lines {
        let fail = |message: String| LeRobotError::File { path: path.clone(), message };
        let values = [
            ("episode_chunk", line.episode_index / info.chunks_size.max(1)),
            ("episode_index", line.episode_index),
        ];
        let table = fill_template(&info.data_path, &values)
            .map_err(|e| fail(format!("meta/info.json: `data_path`: {e}")))?;
        let video = match video_key {
            Some(key) => Some((video_file(info, key, &values).map_err(fail)?, 0.0)),
            None => None,
        };
        out.push(EpisodeRef {
            episode: line.episode_index,
            tasks: line.tasks,
            length: line.length,
            table,
            video,
        });
    }
    Ok(out)
}

/// The episodes of a v3.0 dataset: the tables under `meta/episodes/` (`episode_index`, `tasks`,
/// `length`, `data/chunk_index`, `data/file_index`), many episodes to a data file.
fn episodes_v3(src: &Path, info: &Info, video_key: Option<&str>) -> Result<Vec<EpisodeRef>, LeRobotError> {
    let dir = src.join("meta").join("episodes");
    let mut files = Vec::new();
    let mut stack = vec![dir.clone()];
    while let Some(d) = stack.pop() {
        let entries = std::fs::read_dir(&d)
            .map_err(|e| LeRobotError::File { path: d.clone(), message: e.to_string() })?;
        for entry in entries.flatten() {
            let path = entry.path();
            if path.is_dir() {
                stack.push(path);
            } else if path.extension().is_some_and(|e| e == "parquet") {
                files.push(path);
            }
        }
    }
    files.sort();
    if files.is_empty() {
        return Err(LeRobotError::File { path: dir, message: "holds no episode table".into() });
    }
    let mut out = Vec::new();
    for file in files {
        let table = Table::read(&file)
            .map_err(|e| LeRobotError::File { path: file.clone(), message: e.to_string() })?;
        let error = |e: TableError| LeRobotError::File { path: file.clone(), message: e.to_string() };
        for row in 0..table.len() {
            let episode = table.int(row, "episode_index").map_err(error)?;
            let chunk = table.int(row, "data/chunk_index").map_err(error)?;
            let index = table.int(row, "data/file_index").map_err(error)?;
            let data = fill_template(&info.data_path, &[("chunk_index", chunk), ("file_index", index)])
                .map_err(|e| LeRobotError::File {
                    path: file.clone(),
                    message: format!("meta/info.json: `data_path`: {e}"),
                })?;
            let video = match video_key {
                Some(key) => {
                    let column = |name: &str| format!("videos/{key}/{name}");
                    let values = [
                        ("chunk_index", table.int(row, &column("chunk_index")).map_err(error)?),
                        ("file_index", table.int(row, &column("file_index")).map_err(error)?),
                    ];
                    let path = video_file(info, key, &values)
                        .map_err(|message| LeRobotError::File { path: file.clone(), message })?;
                    Some((path, table.number(row, &column("from_timestamp")).map_err(error)?))
                }
                None => None,
            };
            out.push(EpisodeRef {
                episode,
                tasks: table.strings(row, "tasks").map_err(error)?,
                length: usize::try_from(table.int(row, "length").map_err(error)?).unwrap_or(0),
                table: data,
                video,
            });
        }
    }
    out.sort_by_key(|e| e.episode);
    Ok(out)
}

/// The video file of feature `key` from `info.json`'s `video_path` and the episode's `values`.
fn video_file(info: &Info, key: &str, values: &[(&str, i64)]) -> Result<String, String> {
    let template =
        info.video_path.as_deref().ok_or("meta/info.json has no `video_path` for the video feature")?;
    fill_template(&template.replace("{video_key}", key), values)
        .map_err(|e| format!("meta/info.json: `video_path`: {e}"))
}

/// `template` with `{name}` and `{name:0Nd}` replaced by `values`' integers.
pub fn fill_template(template: &str, values: &[(&str, i64)]) -> Result<String, String> {
    let mut out = String::new();
    let mut rest = template;
    while let Some(open) = rest.find('{') {
        out.push_str(&rest[..open]);
        let close = rest[open..].find('}').ok_or_else(|| format!("unclosed `{{` in {template:?}"))? + open;
        let (name, spec) = rest[open + 1..close].split_once(':').unwrap_or((&rest[open + 1..close], ""));
        let value = values
            .iter()
            .find(|(n, _)| *n == name)
            .map(|(_, v)| *v)
            .ok_or_else(|| format!("{template:?} names `{name}`, which is not one of the episode's"))?;
        let width = match spec.strip_prefix('0').and_then(|s| s.strip_suffix('d')) {
            Some(digits) => {
                digits.parse::<usize>().map_err(|_| format!("format `{spec}` in {template:?}"))?
            }
            None if spec.is_empty() || spec == "d" => 0,
            None => return Err(format!("format `{spec}` in {template:?}; expected `0Nd`")),
        };
        out.push_str(&format!("{value:0width$}"));
        rest = &rest[close + 1..];
    }
    out.push_str(rest);
    Ok(out)
}

/// How a depth feature stores its values.
#[derive(Debug, Clone, Copy)]
enum DepthLayout {
    /// `width · height` floats a row.
    Floats { width: usize, height: usize },
    /// A 16-bit grey PNG a row.
    Png,
}

/// Where the mapped features' frames come from.
struct Sources {
    /// The camera is a video feature.
    video: bool,
    depth: Option<DepthLayout>,
}

/// Checks `info.json` against the mapping: a version this importer reads, the camera an image
/// feature or a video of a codec [`video`](super::video) decodes, the pose a float feature of
/// enough values, the depth a float image or an image feature.
fn check_info(info: &Info, mapping: &LeRobotMapping, path: &Path) -> Result<Sources, LeRobotError> {
    let fail = |message: String| LeRobotError::File { path: path.to_owned(), message };
    if !["v2.0", "v2.1", "v3.0"].contains(&info.codebase_version.as_str()) {
        return Err(fail(format!(
            "codebase_version {:?}; expected v2.0, v2.1 or v3.0",
            info.codebase_version
        )));
    }
    let feature = |name: &str, key: &str| {
        info.features.get(name).ok_or_else(|| {
            let known: Vec<&str> = info.features.keys().map(String::as_str).collect();
            fail(format!(
                "the mapping's `{key}` names feature `{name}`, which is not in `features` ({})",
                known.join(", ")
            ))
        })
    };
    let camera = feature(&mapping.camera, "camera")?;
    let video = match camera.dtype.as_str() {
        "image" => false,
        "video" => {
            // LeRobot v2.x keeps the codec in the feature's `info`, v3.0 in its `video_info` too.
            let codec = ["info", "video_info"]
                .iter()
                .find_map(|k| camera.extra.get(*k)?.get("video.codec")?.as_str())
                .unwrap_or("unknown");
            Codec::of_name(codec)
                .map_err(|e| fail(format!("feature `{}` is a video of {e}", mapping.camera)))?;
            true
        }
        other => {
            return Err(fail(format!(
                "feature `{}` has dtype {other:?}; expected an image or a video",
                mapping.camera
            )));
        }
    };
    let pose = feature(&mapping.pose, "pose")?;
    let values: usize = pose.shape.iter().product();
    if !pose.dtype.starts_with("float") || values < mapping.pose_offset + mapping.pose_format.len() {
        return Err(fail(format!(
            "feature `{}` is {} of shape {:?}; the mapping reads {} floats from value {}",
            mapping.pose,
            pose.dtype,
            pose.shape,
            mapping.pose_format.len(),
            mapping.pose_offset
        )));
    }
    let depth = match &mapping.depth {
        None => None,
        Some(name) => {
            let depth = feature(name, "depth")?;
            Some(match (depth.dtype.as_str(), depth.shape.as_slice()) {
                ("image", _) => DepthLayout::Png,
                (dtype, &[height, width] | &[height, width, 1] | &[1, height, width])
                    if dtype.starts_with("float") =>
                {
                    DepthLayout::Floats { width, height }
                }
                (dtype, shape) => {
                    return Err(fail(format!(
                        "feature `{name}` is {dtype} of shape {shape:?}; the mapping's `depth` must be an image \
                         feature (16-bit PNG) or floats of shape [height, width]"
                    )));
                }
            })
        }
    };
    Ok(Sources { video, depth })
}

/// One episode read and checked, its frames decoded.
struct Loaded {
    episode: i64,
    instruction: String,
    steps: Vec<SourceStep>,
}

/// A data table, read once, and its rows by `episode_index` (a v3.0 file holds many episodes;
/// `None` for a table without the column, all of which is one episode's).
struct DataTable {
    table: Table,
    by_episode: Option<BTreeMap<i64, Vec<usize>>>,
}

impl DataTable {
    fn read(path: &Path) -> Result<Self, TableError> {
        let table = Table::read(path)?;
        let by_episode = if table.has_column("episode_index") {
            let mut rows: BTreeMap<i64, Vec<usize>> = BTreeMap::new();
            for row in 0..table.len() {
                rows.entry(table.int(row, "episode_index")?).or_default().push(row);
            }
            Some(rows)
        } else {
            None
        };
        Ok(Self { table, by_episode })
    }

    fn rows_of(&self, episode: i64) -> Vec<usize> {
        match &self.by_episode {
            Some(rows) => rows.get(&episode).cloned().unwrap_or_default(),
            None => (0..self.table.len()).collect(),
        }
    }
}

/// The last data table and video file opened, by path relative to the dataset: consecutive
/// episodes of a v3.0 dataset share them, and only one of each is held at a time.
#[derive(Default)]
struct Open {
    table: Option<(String, DataTable)>,
    video: Option<(String, VideoFile)>,
}

fn load(
    src: &Path,
    open: &mut Open,
    episode: EpisodeRef,
    mapping: &LeRobotMapping,
    depth_layout: Option<DepthLayout>,
) -> Result<Loaded, LeRobotError> {
    let EpisodeRef { episode, tasks, length, table, video } = episode;
    let fail = |message: String| LeRobotError::Episode { episode, message };
    let table_error = |e: TableError| fail(e.to_string());
    let instruction = tasks.first().map(|t| t.trim().to_owned()).filter(|t| !t.is_empty());
    let instruction = instruction.ok_or_else(|| fail("the episode's `tasks` holds no task".into()))?;
    if open.table.as_ref().is_none_or(|(path, _)| *path != table) {
        open.table = Some((table.clone(), DataTable::read(&src.join(&table)).map_err(table_error)?));
    }
    let data = &open.table.as_ref().expect("opened above").1;
    let (table, rows) = (&data.table, data.rows_of(episode));
    if rows.len() != length || rows.is_empty() {
        return Err(fail(format!(
            "{}: {} rows of episode {episode}; its metadata says `length` {length} (at least 1)",
            table.path().display(),
            rows.len()
        )));
    }
    let (offset, len) = (mapping.pose_offset, mapping.pose_format.len());
    let mut poses = Vec::with_capacity(rows.len());
    let mut times = Vec::with_capacity(rows.len());
    for &row in &rows {
        let values = table.numbers(row, &mapping.pose).map_err(table_error)?;
        let bad = |message: String| {
            table_error(TableError::Value {
                path: table.path().to_owned(),
                row,
                column: mapping.pose.clone(),
                message,
            })
        };
        let part = values.get(offset..offset + len).ok_or_else(|| {
            bad(format!("{} values; the mapping reads {len} from value {offset}", values.len()))
        })?;
        if let Some(i) = part.iter().position(|v| !v.is_finite()) {
            return Err(bad(format!("value {} is {}", offset + i, part[i])));
        }
        poses.push(mapping.pose_format.pose(part).map_err(bad)?);
        times.push(table.number(row, "timestamp").map_err(table_error)?);
    }
    let frames = match video {
        Some((path, from)) => {
            let times: Vec<f64> = times.iter().map(|t| from + t).collect();
            let video_error = |e: VideoError| fail(format!("feature `{}`: {e}", mapping.camera));
            if open.video.as_ref().is_none_or(|(current, _)| *current != path) {
                open.video = Some((path.clone(), VideoFile::open(&src.join(&path)).map_err(video_error)?));
            }
            let (_, video) = open.video.as_mut().expect("opened above");
            video.frames_at(&times, VIDEO_TOLERANCE_S).map_err(video_error)?
        }
        None => image_frames(table, &rows, mapping).map_err(table_error)?,
    };
    if let Some(k) = frames.iter().position(|f| f.dimensions() != frames[0].dimensions()) {
        return Err(fail(format!(
            "frame {k} is {:?}; frame 0 is {:?}",
            frames[k].dimensions(),
            frames[0].dimensions()
        )));
    }
    let mut depth: Vec<Option<DepthImage>> = match (&mapping.depth, depth_layout) {
        (Some(name), Some(layout)) => {
            let scale = mapping.depth_scale.unwrap_or(match layout {
                DepthLayout::Floats { .. } => 1.0,
                DepthLayout::Png => 0.001,
            });
            let images = depth_images(table, &rows, name, layout, scale).map_err(table_error)?;
            if let Some(k) =
                images.iter().position(|d| (d.width, d.height) != (frames[0].width(), frames[0].height()))
            {
                return Err(fail(format!(
                    "{}: row {}: depth `{name}` is {}x{}; the colour frame is {}x{}",
                    table.path().display(),
                    rows[k],
                    images[k].width,
                    images[k].height,
                    frames[0].width(),
                    frames[0].height()
                )));
            }
            images.into_iter().map(Some).collect()
        }
        _ => Vec::new(),
    };
    depth.resize_with(frames.len(), || None);
    let steps = frames
        .into_iter()
        .zip(depth)
        .enumerate()
        .map(|(k, (rgb, depth))| SourceStep { time: times[k] - times[0], pose: poses[k], rgb, depth })
        .collect();
    Ok(Loaded { episode, instruction, steps })
}

/// The depth of `rows` from feature `name`, in metres (`scale` metres per stored value; 0 and
/// non-finite values are no return, `+∞`).
fn depth_images(
    table: &Table,
    rows: &[usize],
    name: &str,
    layout: DepthLayout,
    scale: f64,
) -> Result<Vec<DepthImage>, TableError> {
    rows.par_iter()
        .map(|&row| {
            let bad = |message: String| TableError::Value {
                path: table.path().to_owned(),
                row,
                column: name.to_owned(),
                message,
            };
            let (width, height, values): (usize, usize, Vec<f64>) = match layout {
                DepthLayout::Floats { width, height } => {
                    let values = table.numbers(row, name)?;
                    if values.len() != width * height {
                        return Err(bad(format!("{} values; expected {height} × {width}", values.len())));
                    }
                    (width, height, values)
                }
                DepthLayout::Png => {
                    let image::DynamicImage::ImageLuma16(grey) = table_image(table, row, name)? else {
                        return Err(bad("expected a 16-bit grey PNG".into()));
                    };
                    let (w, h) = (grey.width() as usize, grey.height() as usize);
                    (w, h, grey.into_raw().into_iter().map(f64::from).collect())
                }
            };
            if let Some(i) = values.iter().position(|&v| v < 0.0) {
                return Err(bad(format!(
                    "pixel ({}, {}) is {}; depth must be ≥ 0",
                    i % width,
                    i / width,
                    values[i]
                )));
            }
            let depth = values
                .into_iter()
                .map(|v| if v > 0.0 && v.is_finite() { (v * scale) as f32 } else { f32::INFINITY })
                .collect();
            Ok(DepthImage { width: width as u32, height: height as u32, depth })
        })
        .collect()
}

/// The frames of an `image` feature: PNG or JPEG bytes in the table's rows.
fn image_frames(
    table: &Table,
    rows: &[usize],
    mapping: &LeRobotMapping,
) -> Result<Vec<image::RgbImage>, TableError> {
    rows.par_iter().map(|&row| Ok(table_image(table, row, &mapping.camera)?.into_rgb8())).collect()
}

/// The image in `row` of an `image` feature's `column`: PNG or JPEG bytes, as LeRobot stores them.
fn table_image(table: &Table, row: usize, column: &str) -> Result<image::DynamicImage, TableError> {
    image::load_from_memory(table.bytes(row, column, Some("bytes"))?).map_err(|e| TableError::Value {
        path: table.path().to_owned(),
        row,
        column: column.to_owned(),
        message: format!("not a decodable image: {e}"),
    })
}

fn create(
    out: &Path,
    mapping: &LeRobotMapping,
    source: [u32; 2],
) -> Result<(DatasetWriter, CameraSpec), LeRobotError> {
    let camera = resized_camera(
        "front",
        mapping.hfov_degrees,
        source,
        [mapping.width, mapping.height],
        mapping.mount(),
    );
    let spec = DatasetSpec {
        generator: Generator { name: "span-nav data import lerobot".into(), seed: mapping.occupancy.seed },
        grid: mapping.grid,
        cameras: vec![camera.clone()],
        trajectory_waypoints: mapping.waypoints,
        splits: vec![mapping.split.clone()],
        samples_per_shard: 4096,
    };
    Ok((DatasetWriter::create(out, spec)?, camera))
}

/// The camera the source's depth was seen with, for back-projection: `source` pixels across the
/// mapping's field of view, on its mount.
fn source_camera(mapping: &LeRobotMapping, source: (u32, u32)) -> CameraSpec {
    CameraSpec::from_hfov("source", source.0, source.1, mapping.hfov_degrees.to_radians(), mapping.mount())
}

/// Imports the LeRobot dataset in `src` into a new dataset at `out` through `mapping`. A bad
/// episode is an error naming it, its file, row and column, or, with `skip_bad`, a skip counted
/// in the summary.
pub fn import(
    src: &Path,
    out: &Path,
    mapping: &LeRobotMapping,
    skip_bad: bool,
) -> Result<ImportSummary, LeRobotError> {
    mapping.validate().map_err(|e| LeRobotError::File { path: out.to_owned(), message: e.to_string() })?;
    let read = |name: &str| {
        let path = src.join("meta").join(name);
        std::fs::read_to_string(&path)
            .map(|t| (t, path.clone()))
            .map_err(|e| LeRobotError::File { path, message: e.to_string() })
    };
    let (text, info_path) = read("info.json")?;
    let info: Info = serde_json::from_str(&text).map_err(|e| LeRobotError::File {
        path: info_path.clone(),
        message: format!("not a LeRobot info.json: {e}"),
    })?;
    let sources = check_info(&info, mapping, &info_path)?;
    let video_key = sources.video.then_some(mapping.camera.as_str());
    let episodes = if info.codebase_version == "v3.0" {
        episodes_v3(src, &info, video_key)?
    } else {
        episodes_v2(src, &info, video_key)?
    };
    let scene = mapping.scene.clone().unwrap_or_else(|| {
        src.canonicalize()
            .ok()
            .and_then(|p| p.file_name()?.to_str().map(str::to_owned))
            .unwrap_or_else(|| "lerobot".into())
    });
    let mut summary = ImportSummary::default();
    let mut open = Open::default();
    let mut output: Option<(DatasetWriter, CameraSpec, (u32, u32))> = None;
    for reference in episodes {
        let loaded = load(src, &mut open, reference, mapping, sources.depth).and_then(|l| match &output {
            Some((_, _, size)) if *size != l.steps[0].rgb.dimensions() => Err(LeRobotError::Episode {
                episode: l.episode,
                message: format!(
                    "frames are {:?}; the dataset's first were {size:?}",
                    l.steps[0].rgb.dimensions()
                ),
            }),
            _ => Ok(l),
        });
        let episode = match loaded {
            Ok(episode) => episode,
            Err(LeRobotError::Episode { episode, message }) if skip_bad => {
                summary.skipped.push((format!("episode {episode}"), message));
                continue;
            }
            Err(e) => return Err(e),
        };
        let (writer, camera, size) = match &mut output {
            Some(output) => output,
            None => {
                let size = episode.steps[0].rgb.dimensions();
                let (writer, camera) = create(out, mapping, [size.0, size.1])?;
                output.insert((writer, camera, size))
            }
        };
        let source = source_camera(mapping, *size);
        let key = format!("{scene}-{:06}", episode.episode);
        let labels = DepthLabels { source_camera: &source, grid: &mapping.grid, config: &mapping.occupancy };
        let output = StepOutput {
            camera,
            waypoints: mapping.waypoints,
            spacing: mapping.spacing,
            labels: mapping.depth.is_some().then_some(labels),
        };
        let steps = write_steps(writer, &key, episode.steps, &output).map_err(|e| match e {
            StepError::Dataset(e) => LeRobotError::Dataset(e),
            StepError::Step(message) => LeRobotError::Episode { episode: episode.episode, message },
        })?;
        summary.frames += steps.len();
        let instructions = [episode.instruction];
        let walk = VlnWalk { key: &key, scene: &scene, instructions: &instructions, first_only: true, steps };
        add_vln_episodes(writer, walk, Splits { split: &mapping.split, val_scenes: &[] }, &mut summary)?;
    }
    let Some((writer, _, _)) = output else {
        return Err(LeRobotError::File { path: src.to_owned(), message: summary.nothing_imported() });
    };
    writer.finish()?;
    Ok(summary)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn templates_fill_as_pythons_format_does() {
        let path = fill_template(
            "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet",
            &[("episode_chunk", 1), ("episode_index", 1042)],
        )
        .unwrap();
        assert_eq!(path, "data/chunk-001/episode_001042.parquet");
        assert!(fill_template("{camera}/x", &[("episode_index", 1)]).unwrap_err().contains("`camera`"));
        assert!(fill_template("{episode_index:x}", &[("episode_index", 1)]).unwrap_err().contains("format"));
    }

    #[test]
    fn each_pose_layout_gives_the_planar_pose() {
        let yaw = 0.7f64;
        let (s, c) = yaw.sin_cos();
        let quaternion = [1.0, 2.0, 0.3, 0.0, 0.0, (yaw / 2.0).sin(), (yaw / 2.0).cos()];
        let matrix = [c, -s, 0.0, 1.0, s, c, 0.0, 2.0, 0.0, 0.0, 1.0, 0.3, 0.0, 0.0, 0.0, 1.0];
        for (format, values) in [
            (PoseFormat::XYaw, &[1.0, 2.0, yaw][..]),
            (PoseFormat::XyzQuaternion, &quaternion),
            (PoseFormat::Matrix4, &matrix),
        ] {
            let p = format.pose(values).unwrap();
            assert!(
                (p.x - 1.0).abs() < 1e-12 && (p.y - 2.0).abs() < 1e-12 && (p.yaw - yaw).abs() < 1e-12,
                "{format:?}"
            );
        }
        let e = PoseFormat::XyzQuaternion.pose(&[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 2.0]).unwrap_err();
        assert!(e.contains("norm is 2.0000"), "{e}");
    }
}
