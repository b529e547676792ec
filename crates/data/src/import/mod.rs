//! `data import FORMAT SRC --out DIR`: the peers' datasets converted into dataset format v2, one
//! module per format. Every importer writes through [`DatasetWriter`](crate::dataset::DatasetWriter)
//! (so an interrupted import leaves nothing that opens as a dataset), checks every record as it
//! is written, and returns an [`ImportSummary`].
//!
//! * [`internnav`]: InternData-N1 in InternNav's per-scene LeRobot v2.1 layout (parquet tables,
//!   frame and depth files), poses from the camera's, occupancy labels from depth.
//! * [`lerobot`]: a generic LeRobot dataset (v2.0, v2.1, v3.0; image or video features, and
//!   depth) through a TOML mapping of its features.
//! * [`video`]: MP4 files of AV1 or H.264, decoded without FFmpeg.
//! * [`streamvln`]: StreamVLN / NaVILA-style trajectories (`annotations.json` and frame folders),
//!   poses integrated from the discrete actions.

pub mod internnav;
pub mod lerobot;
pub mod streamvln;
pub mod table;
pub mod video;

use std::fmt;
use std::path::Path;

use image::RgbImage;
use image::imageops::{FilterType, resize};
use rayon::prelude::*;

use crate::camera::{CameraMount, CameraSpec};
use crate::config::{Invalid, Validate, require_counts};
use crate::dataset::{DatasetError, DatasetWriter, EpisodeRecord, StepRecord, TaskKind};
use crate::grid::GridSpec;
use crate::pose::Pose2;
use crate::realworld::{DepthFrame, DepthImage, DepthOccupancyConfig, depth_to_occupancy};
use crate::trajectory::Trajectory;

/// What an import wrote and what it left out.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ImportSummary {
    pub episodes: usize,
    pub steps: usize,
    pub frames: usize,
    /// Steps with an occupancy label.
    pub annotated_steps: usize,
    /// `(source episode, why)` of each episode left out (with `--skip-bad-episodes`).
    pub skipped: Vec<(String, String)>,
}

impl ImportSummary {
    /// Why an import that wrote no episode failed: "has no episode to import", with how many
    /// were skipped and the first reason.
    pub fn nothing_imported(&self) -> String {
        match self.skipped.first() {
            Some((episode, why)) => {
                format!("has no episode to import ({} skipped; {episode}: {why})", self.skipped.len())
            }
            None => "has no episode to import".into(),
        }
    }
}

impl fmt::Display for ImportSummary {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{} episodes, {} steps, {} frames, {} annotated steps; {} episodes skipped",
            self.episodes,
            self.steps,
            self.frames,
            self.annotated_steps,
            self.skipped.len()
        )?;
        for (episode, why) in &self.skipped {
            write!(f, "\n  skipped {episode}: {why}")?;
        }
        Ok(())
    }
}

/// `image` at `camera`'s size (bilinear), unchanged when it already is.
pub fn fit_to_camera(image: RgbImage, camera: &CameraSpec) -> RgbImage {
    if image.dimensions() == (camera.width, camera.height) {
        image
    } else {
        resize(&image, camera.width, camera.height, FilterType::Triangle)
    }
}

/// `depth` resized to `camera` (nearest neighbour, so no depth is made up between surfaces).
fn fit_depth(depth: &DepthImage, camera: &CameraSpec) -> Vec<f32> {
    if (depth.width, depth.height) == (camera.width, camera.height) {
        return depth.depth.clone();
    }
    let grey =
        image::ImageBuffer::<image::Luma<f32>, &[f32]>::from_raw(depth.width, depth.height, &depth.depth[..])
            .expect("a depth image holds width · height values");
    resize(&grey, camera.width, camera.height, FilterType::Nearest).into_raw()
}

/// One step of a source walk, read and checked.
pub struct SourceStep {
    /// Seconds from the walk's first step.
    pub time: f64,
    /// The robot's pose (REP-103, metres and radians).
    pub pose: Pose2,
    pub rgb: RgbImage,
    /// The depth (metres) seen with `rgb`, where the source has it.
    pub depth: Option<DepthImage>,
}

/// How a walk's steps are written: the dataset's camera, the labels' `M` waypoints `spacing`
/// metres apart, and where depth becomes occupancy labels.
pub struct StepOutput<'a> {
    pub camera: &'a CameraSpec,
    pub waypoints: usize,
    pub spacing: f64,
    pub labels: Option<DepthLabels<'a>>,
}

/// The depth-to-occupancy labelling of a source: the camera its depth was seen with, the grid
/// and the pipeline's parameters.
pub struct DepthLabels<'a> {
    pub source_camera: &'a CameraSpec,
    pub grid: &'a GridSpec,
    pub config: &'a DepthOccupancyConfig,
}

/// Why a walk's steps were not written.
#[derive(Debug, thiserror::Error)]
pub enum StepError {
    #[error(transparent)]
    Dataset(#[from] DatasetError),
    /// A step that cannot be labelled: the message names it.
    #[error("{0}")]
    Step(String),
}

/// Writes `steps` under `key`: each frame resized to the output's camera and, where a step has
/// depth, the depth (nearest neighbour) and its occupancy labels (`depth_to_occupancy` of that
/// frame alone), in parallel. Returns the step records, each labelled with the trajectory
/// resampled from the poses that follow it.
pub fn write_steps(
    writer: &mut DatasetWriter,
    key: &str,
    steps: Vec<SourceStep>,
    output: &StepOutput,
) -> Result<Vec<StepRecord>, StepError> {
    let poses: Vec<Pose2> = steps.iter().map(|s| s.pose).collect();
    let times: Vec<f64> = steps.iter().map(|s| s.time).collect();
    let shared: &DatasetWriter = writer;
    let written = steps
        .into_par_iter()
        .enumerate()
        .map(|(k, step)| {
            let depth = match (&step.depth, &output.labels) {
                (Some(depth), Some(labels)) => {
                    let frame = DepthFrame { image: depth, camera: labels.source_camera, pose: step.pose };
                    let occupancy = depth_to_occupancy(&[frame], labels.grid, labels.config)
                        .map_err(|e| StepError::Step(format!("frame {k}: depth to occupancy: {e}")))?;
                    let path = shared.write_depth(key, k, 0, &fit_depth(depth, output.camera))?;
                    Some((path, occupancy.occupied))
                }
                _ => None,
            };
            let frame = shared.write_frame(key, k, 0, &fit_to_camera(step.rgb, output.camera))?;
            Ok((frame, depth))
        })
        .collect::<Result<Vec<_>, StepError>>()?;
    let mut records = Vec::with_capacity(written.len());
    for (k, (frame, depth)) in written.into_iter().enumerate() {
        let pose = poses[k];
        let trajectory = Trajectory::from_world_path(&pose, &poses[k..], output.spacing, output.waypoints)
            .map_err(|e| StepError::Step(format!("step {k}: {e}")))?;
        let (depth, occupancy) = match depth {
            Some((path, occupied)) => (vec![path], Some(writer.add_occupancy(&occupied)?)),
            None => (Vec::new(), None),
        };
        records.push(StepRecord {
            time: times[k],
            pose,
            frames: vec![frame],
            depth,
            trajectory,
            occupancy,
            pedestrians: Vec::new(),
        });
    }
    Ok(records)
}

/// The camera `name` of a source camera with `hfov_degrees` across `source` pixels (`[width,
/// height]`, square pixels), its frames resized to `size`: the horizontal field of view as given,
/// the vertical one kept from the source's aspect.
pub fn resized_camera(
    name: &str,
    hfov_degrees: f64,
    source: [u32; 2],
    size: [u32; 2],
    mount: CameraMount,
) -> CameraSpec {
    let tan_h = (hfov_degrees.to_radians() / 2.0).tan();
    let tan_v = tan_h * f64::from(source[1]) / f64::from(source[0]);
    let mut camera = CameraSpec::from_hfov(name, size[0], size[1], hfov_degrees.to_radians(), mount);
    camera.fy = f64::from(size[1]) / 2.0 / tan_v;
    camera
}

/// A line of a LeRobot v2.x `meta/episodes.jsonl` (InternNav's scenes have the same file).
#[derive(Debug, serde::Deserialize)]
pub(crate) struct EpisodeLine {
    pub episode_index: i64,
    pub tasks: Vec<String>,
    pub length: usize,
}

/// The episodes of `path`, a v2.x `meta/episodes.jsonl`, in file order; the error (for `path`)
/// names the line.
pub(crate) fn read_episode_lines(path: &Path) -> Result<Vec<EpisodeLine>, String> {
    let text = std::fs::read_to_string(path).map_err(|e| e.to_string())?;
    text.lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| {
            serde_json::from_str(l)
                .map_err(|e| format!("line {}: expected {{episode_index, tasks, length}}: {e}", i + 1))
        })
        .collect()
}

/// The split of an importer's `val_scenes`.
const VAL: &str = "val";

/// Where an importer's episodes go: `split`, but the episodes of `val_scenes`, which go to `val`.
#[derive(Debug, Clone, Copy)]
pub struct Splits<'a> {
    pub split: &'a str,
    pub val_scenes: &'a [String],
}

impl Splits<'_> {
    /// The dataset's splits: `split`, and `val` when some scenes go there.
    pub fn names(&self) -> Vec<String> {
        if self.val_scenes.is_empty() || self.split == VAL {
            vec![self.split.to_owned()]
        } else {
            vec![self.split.to_owned(), VAL.into()]
        }
    }

    pub fn of(&self, scene: &str) -> &str {
        if self.val_scenes.iter().any(|s| s == scene) { VAL } else { self.split }
    }
}

/// One walk of a VLN dataset, written as one episode per instruction sharing its steps.
pub struct VlnWalk<'a> {
    /// The episode ids' stem: `{key}-i{instruction}`.
    pub key: &'a str,
    pub scene: &'a str,
    pub instructions: &'a [String],
    /// Only the first instruction's episode.
    pub first_only: bool,
    pub steps: Vec<StepRecord>,
}

/// Adds `walk`'s episodes (the goal: its last pose) to `writer` in the split `splits` gives its
/// scene, counting them in `summary` (steps with an occupancy label as annotated).
pub fn add_vln_episodes(
    writer: &mut DatasetWriter,
    walk: VlnWalk,
    splits: Splits,
    summary: &mut ImportSummary,
) -> Result<(), DatasetError> {
    let goal = walk.steps.last().map(|s| [s.pose.x, s.pose.y]);
    let count = if walk.first_only { 1 } else { walk.instructions.len() };
    let annotated = walk.steps.iter().filter(|s| s.occupancy.is_some()).count();
    for (i, instruction) in walk.instructions.iter().take(count).enumerate() {
        writer.add_episode(&EpisodeRecord {
            episode_id: format!("{}-i{i}", walk.key),
            scene_id: walk.scene.to_owned(),
            split: splits.of(walk.scene).to_owned(),
            task: TaskKind::Vln,
            instruction: instruction.clone(),
            goal,
            steps: walk.steps.clone(),
        })?;
        summary.episodes += 1;
        summary.steps += walk.steps.len();
        summary.annotated_steps += annotated;
    }
    Ok(())
}

/// The keys every importer's config shares: a field of view under 180°, a frame size, `M`
/// waypoints and a valid grid (each config checks its positive numbers itself).
pub fn validate_output(
    hfov_degrees: f64,
    size: [u32; 2],
    waypoints: usize,
    grid: &GridSpec,
) -> Result<(), Invalid> {
    if hfov_degrees >= 180.0 {
        return Err(Invalid::new("hfov_degrees", format!("expected less than 180, got {hfov_degrees}")));
    }
    require_counts(&[("width", size[0]), ("height", size[1])])?;
    require_counts(&[("waypoints", waypoints)])?;
    grid.validate().map_err(|e| e.within("grid"))
}
