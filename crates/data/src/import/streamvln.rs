//! `data import streamvln SRC --out DIR`: StreamVLN / NaVILA-style VLN trajectories.
//!
//! ```text
//! SRC/annotations.json         [{"id": 577, "video": "images/17DRP5sb8fy_r2r_000577",
//!                                "instructions": ["Walk past the sofa ...", ...],
//!                                "actions": [-1, 1, 1, 2, 3, 1, ...]}, ...]
//! SRC/<video>/rgb/<frame>.jpg  one frame per entry of `actions`, in name order
//! ```
//!
//! As StreamVLN's loader reads it: frame `k` is seen before action `actions[k + 1]` is taken,
//! `actions[0]` is a placeholder (StreamVLN writes −1) and the last frame is followed by the stop.
//! Actions are 0 stop, 1 forward, 2 turn left, 3 turn right; the sizes are configurable
//! ([`StreamVlnConfig`], 0.25 m and 15° by default). `instructions` is a string or a list.
//!
//! What is derived: the poses, integrated from the actions from the origin (REP-103: x forward,
//! y left, yaw counter-clockwise), so the manifest says `"poses": "integrated_from_actions"`;
//! each step's ground-truth trajectory, resampled from the poses that follow it exactly as the
//! generator's labels are; the camera, a pinhole of the configured horizontal field of view at
//! the configured height, with the frames resized to the configured size; the goal, the last
//! pose. One VLN episode per instruction (or the first only), sharing the episode's frames.
//! What is lost: no depth and no occupancy (the steps are unannotated); step times are the
//! action index (the source has no timing); the scene is the video name up to its first `_`
//! (Matterport scene ids have none).

use std::path::{Path, PathBuf};

use image::RgbImage;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use serde_json::Value;

use super::{
    ImportSummary, SourceStep, Splits, StepError, StepOutput, VlnWalk, add_vln_episodes, resized_camera,
    validate_output, write_steps,
};
use crate::camera::{CameraMount, CameraSpec};
use crate::config::{Invalid, Validate, require_positive_all};
use crate::dataset::{DatasetError, DatasetSpec, DatasetWriter, Generator, PoseSource};
use crate::grid::GridSpec;
use crate::pose::Pose2;

/// How a StreamVLN dataset becomes format v2 (`data import streamvln --config FILE`, TOML).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct StreamVlnConfig {
    /// Metres of one forward action.
    pub forward: f64,
    /// Degrees of one turn action.
    pub turn_degrees: f64,
    /// The source camera's horizontal field of view, degrees.
    pub hfov_degrees: f64,
    /// The camera's height above the floor, metres.
    pub camera_height: f64,
    /// The dataset's frame size; frames are resized to it.
    pub width: u32,
    pub height: u32,
    /// `M` waypoints per trajectory, `spacing` metres apart.
    pub waypoints: usize,
    pub spacing: f64,
    /// The split every episode goes to, but those of `val_scenes`.
    pub split: String,
    /// Scenes whose episodes go to the `val` split (held-out scenes, as R2R's val-unseen).
    pub val_scenes: Vec<String>,
    /// `true`: one episode per annotation, with its first instruction only.
    pub first_instruction_only: bool,
    /// The occupancy grid the manifest declares (no step has a label); a training config's
    /// `vqvae.model` must match it.
    pub grid: GridSpec,
}

impl Default for StreamVlnConfig {
    /// VLN-CE's actions and agent (0.25 m, 15°, camera 0.88 m up, 90° field of view), frames at
    /// 128 × 96, the generator's 8 waypoints 0.25 m apart.
    fn default() -> Self {
        Self {
            forward: 0.25,
            turn_degrees: 15.0,
            hfov_degrees: 90.0,
            camera_height: 0.88,
            width: 128,
            height: 96,
            waypoints: 8,
            spacing: 0.25,
            split: "train".into(),
            val_scenes: Vec::new(),
            first_instruction_only: false,
            grid: GridSpec::default(),
        }
    }
}

impl StreamVlnConfig {
    fn splits(&self) -> Splits<'_> {
        Splits { split: &self.split, val_scenes: &self.val_scenes }
    }
}

impl Validate for StreamVlnConfig {
    fn validate(&self) -> Result<(), Invalid> {
        require_positive_all(&[
            ("forward", self.forward),
            ("turn_degrees", self.turn_degrees),
            ("hfov_degrees", self.hfov_degrees),
            ("camera_height", self.camera_height),
            ("spacing", self.spacing),
        ])?;
        validate_output(self.hfov_degrees, [self.width, self.height], self.waypoints, &self.grid)
    }
}

#[derive(Debug, thiserror::Error)]
pub enum StreamVlnError {
    #[error("{}: {message}", path.display())]
    File { path: PathBuf, message: String },
    #[error("{}: episode {episode}: `{field}`: {message}", path.display())]
    Episode { path: PathBuf, episode: String, field: &'static str, message: String },
    #[error(transparent)]
    Dataset(#[from] DatasetError),
}

/// One entry of `annotations.json`.
#[derive(Debug, Deserialize)]
struct Annotation {
    #[serde(default)]
    id: Option<Value>,
    video: String,
    instructions: Instructions,
    actions: Vec<i64>,
}

#[derive(Debug, Deserialize)]
#[serde(untagged)]
enum Instructions {
    One(String),
    Many(Vec<String>),
}

/// A discrete action.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Action {
    Stop,
    Forward,
    Left,
    Right,
}

impl Action {
    /// StreamVLN's code: 0 stop, 1 forward, 2 left, 3 right.
    pub fn from_code(code: i64) -> Option<Self> {
        match code {
            0 => Some(Self::Stop),
            1 => Some(Self::Forward),
            2 => Some(Self::Left),
            3 => Some(Self::Right),
            _ => None,
        }
    }
}

/// The poses after each of `actions` from `start` (`actions.len() + 1` poses, `start` first):
/// forward moves `forward` metres along the heading, left and right turn by `turn` radians.
/// `None` at a stop.
pub fn integrate(start: Pose2, actions: &[Action], forward: f64, turn: f64) -> Option<Vec<Pose2>> {
    let mut poses = vec![start];
    for action in actions {
        let p = *poses.last().expect("starts with one");
        poses.push(match action {
            Action::Forward => {
                Pose2 { x: p.x + forward * p.yaw.cos(), y: p.y + forward * p.yaw.sin(), yaw: p.yaw }
            }
            Action::Left => Pose2 { yaw: p.yaw + turn, ..p },
            Action::Right => Pose2 { yaw: p.yaw - turn, ..p },
            Action::Stop => return None,
        });
    }
    Some(poses)
}

/// The dataset's camera: `config`'s field of view and size for frames of `source` pixels
/// (`[width, height]`), whose vertical field of view the resize keeps.
pub fn camera(config: &StreamVlnConfig, source: [u32; 2]) -> CameraSpec {
    let mount = CameraMount { z: config.camera_height, ..CameraMount::default() };
    resized_camera("front", config.hfov_degrees, source, [config.width, config.height], mount)
}

/// A walk (one annotation) read and checked, its frames decoded.
struct Loaded {
    /// The frame key and episode-id stem (the video's name, made safe).
    name: String,
    scene: String,
    instructions: Vec<String>,
    poses: Vec<Pose2>,
    frames: Vec<RgbImage>,
}

/// `[A-Za-z0-9_-.]` only.
fn safe(name: &str) -> String {
    name.chars().map(|c| if c.is_ascii_alphanumeric() || "_-.".contains(c) { c } else { '-' }).collect()
}

/// The frame files of `dir`, in name order.
fn frame_files(dir: &Path) -> std::io::Result<Vec<PathBuf>> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.extension()
                .and_then(|e| e.to_str())
                .is_some_and(|e| ["jpg", "jpeg", "png"].contains(&e.to_ascii_lowercase().as_str()))
        })
        .collect();
    files.sort();
    Ok(files)
}

/// Reads annotation `index` of `annotations` (the file, for errors), its frames under `src`.
fn load(
    src: &Path,
    annotations: &Path,
    index: usize,
    value: Value,
    config: &StreamVlnConfig,
    size: &mut Option<[u32; 2]>,
) -> Result<Loaded, StreamVlnError> {
    let label = value
        .get("video")
        .and_then(Value::as_str)
        .map_or_else(|| format!("#{index}"), |v| format!("#{index} ({v})"));
    let fail = |field: &'static str, message: String| StreamVlnError::Episode {
        path: annotations.to_owned(),
        episode: label.clone(),
        field,
        message,
    };
    let a: Annotation = serde_json::from_value(value).map_err(|e| fail("(entry)", e.to_string()))?;
    let instructions = match a.instructions {
        Instructions::One(text) => vec![text],
        Instructions::Many(list) => list,
    };
    if instructions.is_empty() || instructions.iter().any(|i| i.trim().is_empty()) {
        return Err(fail("instructions", "expected at least one non-empty instruction".into()));
    }
    if a.actions.is_empty() {
        return Err(fail("actions", "is empty; expected one entry per frame".into()));
    }
    let mut actions = Vec::with_capacity(a.actions.len() - 1);
    for (k, &code) in a.actions.iter().enumerate().skip(1) {
        match Action::from_code(code) {
            Some(Action::Stop) => {
                return Err(fail("actions", format!("entry {k} is a stop (0) before the last frame")));
            }
            Some(action) => actions.push(action),
            None => return Err(fail("actions", format!("entry {k} is {code}; expected 0, 1, 2 or 3"))),
        }
    }
    let poses = integrate(
        Pose2 { x: 0.0, y: 0.0, yaw: 0.0 },
        &actions,
        config.forward,
        config.turn_degrees.to_radians(),
    )
    .expect("stops were refused above");
    let dir = src.join(&a.video).join("rgb");
    let files = frame_files(&dir).map_err(|e| fail("video", format!("{}: {e}", dir.display())))?;
    if files.len() != a.actions.len() {
        return Err(fail(
            "video",
            format!(
                "{} holds {} frames; `actions` has {} entries, one per frame",
                dir.display(),
                files.len(),
                a.actions.len()
            ),
        ));
    }
    // Decoded in parallel (rayon's pool), checked in order.
    let decoded: Vec<_> = files.par_iter().map(|file| image::open(file).map(|i| i.into_rgb8())).collect();
    let mut frames = Vec::with_capacity(files.len());
    for (file, image) in files.iter().zip(decoded) {
        let image = image.map_err(|e| fail("video", format!("{}: {e}", file.display())))?;
        let dims = [image.width(), image.height()];
        match size {
            Some(first) if *first != dims => {
                return Err(fail(
                    "video",
                    format!(
                        "{} is {}x{}; the dataset's frames are {}x{}",
                        file.display(),
                        dims[0],
                        dims[1],
                        first[0],
                        first[1]
                    ),
                ));
            }
            _ => *size = Some(dims),
        }
        frames.push(image);
    }
    let video = Path::new(&a.video).file_name().and_then(|n| n.to_str()).unwrap_or(&a.video).to_owned();
    let name = match &a.id {
        Some(Value::Number(n)) => safe(&format!("{video}-{n}")),
        Some(Value::String(s)) => safe(&format!("{video}-{s}")),
        _ => safe(&video),
    };
    let scene = safe(video.split('_').next().unwrap_or(&video));
    Ok(Loaded { name, scene, instructions, poses, frames })
}

/// The dataset writer at `out` and its camera, for frames of `size` pixels.
fn create(
    out: &Path,
    config: &StreamVlnConfig,
    size: [u32; 2],
) -> Result<(DatasetWriter, CameraSpec), StreamVlnError> {
    let camera = camera(config, size);
    let spec = DatasetSpec {
        generator: Generator { name: "span-nav data import streamvln".into(), seed: 0 },
        grid: config.grid,
        cameras: vec![camera.clone()],
        trajectory_waypoints: config.waypoints,
        splits: config.splits().names(),
        samples_per_shard: 4096,
    };
    let mut writer = DatasetWriter::create(out, spec)?;
    writer.set_pose_source(PoseSource::IntegratedFromActions);
    Ok((writer, camera))
}

/// Writes `walk`'s frames and its episodes (one per instruction, or the first), counting them in
/// `summary`.
fn write_walk(
    writer: &mut DatasetWriter,
    camera: &CameraSpec,
    walk: Loaded,
    config: &StreamVlnConfig,
    out: &Path,
    summary: &mut ImportSummary,
) -> Result<(), StreamVlnError> {
    let steps = walk
        .frames
        .into_iter()
        .zip(&walk.poses)
        .enumerate()
        .map(|(k, (rgb, &pose))| SourceStep { time: k as f64, pose, rgb, depth: None })
        .collect();
    let output = StepOutput { camera, waypoints: config.waypoints, spacing: config.spacing, labels: None };
    let steps = write_steps(writer, &walk.name, steps, &output).map_err(|e| match e {
        StepError::Dataset(e) => StreamVlnError::Dataset(e),
        StepError::Step(message) => {
            StreamVlnError::File { path: out.to_owned(), message: format!("{}: {message}", walk.name) }
        }
    })?;
    summary.frames += steps.len();
    let walk = VlnWalk {
        key: &walk.name,
        scene: &walk.scene,
        instructions: &walk.instructions,
        first_only: config.first_instruction_only,
        steps,
    };
    add_vln_episodes(writer, walk, config.splits(), summary)?;
    Ok(())
}

/// Imports the StreamVLN dataset in `src` into a new dataset at `out`. A bad annotation is an
/// error naming it and its field, or, with `skip_bad`, a skip counted in the summary.
pub fn import(
    src: &Path,
    out: &Path,
    config: &StreamVlnConfig,
    skip_bad: bool,
) -> Result<ImportSummary, StreamVlnError> {
    config.validate().map_err(|e| StreamVlnError::File { path: out.to_owned(), message: e.to_string() })?;
    let annotations = src.join("annotations.json");
    let file_error = |message: String| StreamVlnError::File { path: annotations.clone(), message };
    let text = std::fs::read_to_string(&annotations).map_err(|e| file_error(e.to_string()))?;
    let entries: Vec<Value> = serde_json::from_str(&text)
        .map_err(|e| file_error(format!("expected a JSON list of annotations: {e}")))?;
    let mut summary = ImportSummary::default();
    let mut size = None;
    // Made when the first walk has loaded: its frames' size gives the camera. Each walk is
    // written as soon as it has loaded, so one walk's frames are in memory at a time.
    let mut output: Option<(DatasetWriter, CameraSpec)> = None;
    for (index, value) in entries.into_iter().enumerate() {
        let walk = match load(src, &annotations, index, value, config, &mut size) {
            Ok(walk) => walk,
            Err(StreamVlnError::Episode { episode, field, message, .. }) if skip_bad => {
                summary.skipped.push((episode, format!("`{field}`: {message}")));
                continue;
            }
            Err(e) => return Err(e),
        };
        let (writer, camera) = match &mut output {
            Some(output) => output,
            None => output.insert(create(out, config, size.expect("set by the walk that loaded"))?),
        };
        write_walk(writer, camera, walk, config, out, &mut summary)?;
    }
    let Some((writer, _)) = output else { return Err(file_error("has no annotation to import".into())) };
    writer.finish()?;
    Ok(summary)
}

/// One walk of a StreamVLN folder, for [`write_source`].
#[derive(Debug, Clone, Copy)]
pub struct SourceWalk<'a> {
    /// `images/<name>`, as StreamVLN's generator names videos.
    pub video: &'a str,
    pub instructions: &'a [&'a str],
    /// With StreamVLN's leading placeholder (−1).
    pub actions: &'a [i64],
}

/// Writes a StreamVLN folder at `dir` as StreamVLN's generator lays one out: `annotations.json`
/// and one JPEG frame (`width` × `height`, a gradient that changes from frame to frame) per entry
/// of each walk's `actions` under `<video>/rgb/NNN.jpg`. For tests and trying the importer.
pub fn write_source(dir: &Path, walks: &[SourceWalk], [width, height]: [u32; 2]) -> std::io::Result<()> {
    let mut annotations = Vec::new();
    for (id, walk) in walks.iter().enumerate() {
        let frames = dir.join(walk.video).join("rgb");
        std::fs::create_dir_all(&frames)?;
        for k in 0..walk.actions.len() {
            let image = RgbImage::from_fn(width, height, |u, v| {
                image::Rgb([(u * 255 / width) as u8, (v * 255 / height) as u8, (k * 37 % 256) as u8])
            });
            image.save(frames.join(format!("{k:03}.jpg"))).map_err(std::io::Error::other)?;
        }
        annotations.push(serde_json::json!({
            "id": id, "video": walk.video, "instructions": walk.instructions, "actions": walk.actions,
        }));
    }
    std::fs::write(dir.join("annotations.json"), serde_json::to_string_pretty(&annotations)?)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn actions_integrate_to_poses() {
        use Action::*;
        let turn = 15f64.to_radians();
        let poses =
            integrate(Pose2 { x: 0.0, y: 0.0, yaw: 0.0 }, &[Forward, Left, Left, Forward, Right], 0.25, turn)
                .unwrap();
        assert_eq!(poses.len(), 6);
        let last = poses[5];
        // 0.25 m ahead, then 30° left and 0.25 m along it, then back to 15°.
        let want =
            [0.25 + 0.25 * 30f64.to_radians().cos(), 0.25 * 30f64.to_radians().sin(), 15f64.to_radians()];
        assert!(
            (last.x - want[0]).abs() < 1e-12
                && (last.y - want[1]).abs() < 1e-12
                && (last.yaw - want[2]).abs() < 1e-12
        );
        assert!(integrate(poses[0], &[Forward, Stop], 0.25, turn).is_none());
    }

    #[test]
    fn the_camera_keeps_the_fields_of_view_through_the_resize() {
        let config = StreamVlnConfig { width: 128, height: 128, ..StreamVlnConfig::default() };
        let c = camera(&config, [640, 480]);
        // 90° across: fx = 64; the source's vertical field of view, 2·atan(0.75), over 128 rows.
        assert!((c.fx - 64.0).abs() < 1e-9 && (c.fy - 64.0 / 0.75).abs() < 1e-9, "{c:?}");
        assert_eq!((c.width, c.height, c.mount.z), (128, 128, 0.88));
    }

    #[test]
    fn bad_config_values_name_their_key() {
        let c = StreamVlnConfig { hfov_degrees: 200.0, ..StreamVlnConfig::default() };
        assert_eq!(c.validate().unwrap_err().key, "hfov_degrees");
        let c = StreamVlnConfig { waypoints: 0, ..StreamVlnConfig::default() };
        assert_eq!(c.validate().unwrap_err().key, "waypoints");
    }
}
