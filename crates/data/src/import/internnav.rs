//! `data import internnav SRC --out DIR`: InternData-N1's VLN-CE trajectories in InternNav's
//! per-scene LeRobot v2.1 layout, as `internnav/dataset/internvla_n1_lerobot_dataset.py` reads
//! them.
//!
//! ```text
//! SRC/<scene>/meta/episodes.jsonl   {"episode_index": 0, "tasks": ["Exit the bedroom ..."], "length": 46}
//! SRC/<scene>/data/chunk-000/episode_000000.parquet
//!     action (int32: −1 at the first frame, then the action that led to the frame: 0 stop,
//!     1 forward, 2 left, 3 right), pose.{H}cm_{P}deg (float32 [4, 4], row-major: the camera's
//!     pose, camera-to-world with OpenCV axes, the world being the episode's start frame on the
//!     floor), timestamp, ...
//! SRC/<scene>/videos/chunk-000/observation.images.rgb.{H}cm_{P}deg/episode_000000_{frame}.jpg
//! SRC/<scene>/videos/chunk-000/observation.images.depth.{H}cm_{P}deg/episode_000000_{frame}.png
//!     (16-bit, millimetres along the optical axis, 0 = no return)
//! ```
//!
//! `tasks[0]` holds one or more instructions joined by `<INSTRUCTION_SEP>`. The camera variant
//! (`{H}cm_{P}deg`) is chosen by [`InternNavConfig::camera_height_cm`] and `camera_pitch_deg`;
//! the intrinsics are not in the data: a pinhole of `hfov_degrees` across the source frames (79°,
//! InternNav's Habitat config), square pixels, centred.
//!
//! What is derived: the robot's pose (REP-103, x forward, y left, yaw counter-clockwise) from the
//! camera's, through the camera's mount (`{H}` cm up, pitched `{P}`° down, no roll: a pose that
//! is not such a camera is an error); each step's trajectory, resampled from the poses that follow
//! it exactly as the generator's labels are; the frames resized to the configured camera;
//! occupancy labels from each frame's depth through the paper's real-world pipeline
//! ([`depth_to_occupancy`]), the steps marked annotated; the depth itself, resized. One VLN
//! episode per instruction (or the first only). What is lost: the pixel goals (`goal.*`,
//! `relative_goal_frame_id.*`), the other camera variants, and the source's resolution.

use std::path::{Path, PathBuf};

use image::RgbImage;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::table::{Column, Table, TableError, write_table};
use super::{
    DepthLabels, EpisodeLine, ImportSummary, SourceStep, Splits, StepError, StepOutput, VlnWalk,
    add_vln_episodes, read_episode_lines, resized_camera, validate_output, write_steps,
};
use crate::camera::{CameraMount, CameraSpec};
use crate::config::{Invalid, Validate, require_positive_all};
use crate::dataset::{
    DatasetError, DatasetSpec, DatasetWriter, EpisodeRecord, Generator, metres_to_millimetres,
    millimetres_to_metres,
};
use crate::grid::GridSpec;
use crate::pose::Pose2;
use crate::realworld::{DepthImage, DepthOccupancyConfig};

/// Joins the instructions of one episode's `tasks[0]`.
pub const INSTRUCTION_SEP: &str = "<INSTRUCTION_SEP>";
/// Episodes a LeRobot v2.1 chunk holds.
const CHUNK: i64 = 1000;
/// A camera pose's rotation may differ from the named mount by this much, radians (0.5°).
const MOUNT_TOLERANCE: f64 = 0.5 * std::f64::consts::PI / 180.0;

/// How InternData-N1 becomes format v2 (`data import internnav --config FILE`, TOML).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct InternNavConfig {
    /// The camera variant read: `{camera_height_cm}cm_{camera_pitch_deg}deg`.
    pub camera_height_cm: u32,
    pub camera_pitch_deg: u32,
    /// The source camera's horizontal field of view, degrees.
    pub hfov_degrees: f64,
    /// The dataset's frame size; frames and depth are resized to it.
    pub width: u32,
    pub height: u32,
    /// `M` waypoints per trajectory, `spacing` metres apart.
    pub waypoints: usize,
    pub spacing: f64,
    /// The split every episode goes to, but those of `val_scenes`.
    pub split: String,
    /// Scenes (directory names) whose episodes go to the `val` split.
    pub val_scenes: Vec<String>,
    /// `true`: one episode per source episode, with its first instruction only.
    pub first_instruction_only: bool,
    /// The occupancy grid the labels are made on (a training config's `vqvae.model` must match).
    pub grid: GridSpec,
    /// The depth-to-occupancy pipeline's parameters (`free_ray_stride` 4 by default: see
    /// `DepthOccupancyConfig`).
    pub occupancy: DepthOccupancyConfig,
}

impl Default for InternNavConfig {
    /// The look-down camera InternVLA-N1 trains on (125 cm, 30°), InternNav's 79° field of view,
    /// frames at 128 × 96, the generator's 8 waypoints 0.25 m apart.
    fn default() -> Self {
        Self {
            camera_height_cm: 125,
            camera_pitch_deg: 30,
            hfov_degrees: 79.0,
            width: 128,
            height: 96,
            waypoints: 8,
            spacing: 0.25,
            split: "train".into(),
            val_scenes: Vec::new(),
            first_instruction_only: false,
            grid: GridSpec::default(),
            // InternData-N1's 640 × 480 depth: every fourth pixel's ray in each direction still
            // crosses a 5 cm voxel several times over within the grid.
            occupancy: DepthOccupancyConfig { free_ray_stride: 4, ..DepthOccupancyConfig::default() },
        }
    }
}

impl Validate for InternNavConfig {
    fn validate(&self) -> Result<(), Invalid> {
        require_positive_all(&[("hfov_degrees", self.hfov_degrees), ("spacing", self.spacing)])?;
        if self.camera_height_cm == 0 {
            return Err(Invalid::new("camera_height_cm", "expected at least 1"));
        }
        if self.camera_pitch_deg >= 90 {
            return Err(Invalid::new(
                "camera_pitch_deg",
                format!("expected less than 90, got {}", self.camera_pitch_deg),
            ));
        }
        validate_output(self.hfov_degrees, [self.width, self.height], self.waypoints, &self.grid)
    }
}

impl InternNavConfig {
    fn splits(&self) -> Splits<'_> {
        Splits { split: &self.split, val_scenes: &self.val_scenes }
    }

    /// `{H}cm_{P}deg`, the suffix of the variant's columns and folders.
    pub fn setting(&self) -> String {
        format!("{}cm_{}deg", self.camera_height_cm, self.camera_pitch_deg)
    }

    /// The camera's mount on the robot: `H` cm up, pitched `P`° down.
    pub fn mount(&self) -> CameraMount {
        CameraMount {
            z: f64::from(self.camera_height_cm) / 100.0,
            pitch: f64::from(self.camera_pitch_deg).to_radians(),
            ..CameraMount::default()
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum InternNavError {
    #[error("{}: {message}", path.display())]
    File { path: PathBuf, message: String },
    /// A bad episode: the message names the file, and the row and column where there is one.
    #[error("scene {scene}, episode {episode}: {message}")]
    Episode { scene: String, episode: i64, message: String },
    #[error(transparent)]
    Dataset(#[from] DatasetError),
}

/// The OpenCV optical axes in the REP-103 camera body frame (columns: right → −y, down → −z,
/// forward → x): a camera-to-world rotation is `R_body · A`.
const OPTICAL_TO_BODY: [[f64; 3]; 3] = [[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]];

/// The robot's pose from a camera-to-world pose `pose` (`[4, 4]` row-major, OpenCV axes) of a
/// camera mounted at `mount` (height and pitch; no offset, yaw or roll), or why it is not one.
pub fn robot_pose(pose: &[f64], mount: &CameraMount) -> Result<Pose2, String> {
    let r = |i: usize, j: usize| pose[4 * i + j];
    // R_body = R · Aᵀ.
    let body: [[f64; 3]; 3] = std::array::from_fn(|i| {
        std::array::from_fn(|j| (0..3).map(|k| r(i, k) * OPTICAL_TO_BODY[j][k]).sum())
    });
    let det = body[0][0] * (body[1][1] * body[2][2] - body[1][2] * body[2][1])
        - body[0][1] * (body[1][0] * body[2][2] - body[1][2] * body[2][0])
        + body[0][2] * (body[1][0] * body[2][1] - body[1][1] * body[2][0]);
    if (det - 1.0).abs() > 1e-3 {
        return Err(format!("its rotation has determinant {det:.4}; expected a rotation (1)"));
    }
    // R_body = Rz(yaw) · Ry(pitch): no roll (body[2][1] = 0), pitch from the third row.
    let yaw = body[1][0].atan2(body[0][0]);
    let pitch = (-body[2][0]).clamp(-1.0, 1.0).asin();
    let roll = body[2][1].atan2(body[2][2]);
    if (pitch - mount.pitch).abs() > MOUNT_TOLERANCE || roll.abs() > MOUNT_TOLERANCE {
        return Err(format!(
            "the camera is pitched {:.2}° with roll {:.2}°; the column names a camera pitched {:.0}° without roll",
            pitch.to_degrees(),
            roll.to_degrees(),
            mount.pitch.to_degrees()
        ));
    }
    if pose[12..16] != [0.0, 0.0, 0.0, 1.0] {
        return Err(format!("its last row is {:?}; expected [0, 0, 0, 1]", &pose[12..16]));
    }
    Ok(Pose2 { x: r(0, 3), y: r(1, 3), yaw })
}

/// The camera-to-world pose (`[4, 4]` row-major, OpenCV axes) of a camera at `mount` on a robot
/// at `pose` on the floor: the inverse of [`robot_pose`], as InternNav's renderer writes it.
pub fn camera_pose(pose: Pose2, mount: &CameraMount) -> [f64; 16] {
    let (sy, cy) = pose.yaw.sin_cos();
    let (sp, cp) = mount.pitch.sin_cos();
    let body = [[cy * cp, -sy, cy * sp], [sy * cp, cy, sy * sp], [-sp, 0.0, cp]];
    let mut out = [0.0; 16];
    for i in 0..3 {
        for j in 0..3 {
            out[4 * i + j] = (0..3).map(|k| body[i][k] * OPTICAL_TO_BODY[k][j]).sum();
        }
    }
    (out[3], out[7], out[11], out[15]) = (pose.x, pose.y, mount.z, 1.0);
    out
}

/// Where an episode's files are.
struct EpisodePaths {
    parquet: PathBuf,
    rgb: PathBuf,
    depth: PathBuf,
}

fn episode_paths(scene: &Path, episode: i64, setting: &str) -> EpisodePaths {
    let chunk = format!("chunk-{:03}", episode / CHUNK);
    let videos = scene.join("videos").join(&chunk);
    EpisodePaths {
        parquet: scene.join("data").join(&chunk).join(format!("episode_{episode:06}.parquet")),
        rgb: videos.join(format!("observation.images.rgb.{setting}")),
        depth: videos.join(format!("observation.images.depth.{setting}")),
    }
}

fn frame_name(episode: i64, frame: usize, extension: &str) -> String {
    format!("episode_{episode:06}_{frame}.{extension}")
}

/// An episode read and checked, its frames decoded.
struct Loaded {
    scene: String,
    episode: i64,
    instructions: Vec<String>,
    steps: Vec<SourceStep>,
}

/// A 16-bit millimetre PNG as metres, in the dataset's convention (0, no return, reads as `+∞`,
/// which the labelling takes as no return too).
fn read_depth(path: &Path) -> Result<DepthImage, String> {
    let image = image::open(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let image::DynamicImage::ImageLuma16(grey) = image else {
        return Err(format!("{}: expected a 16-bit grey PNG of millimetres", path.display()));
    };
    let (width, height) = grey.dimensions();
    let depth = grey.into_raw().into_iter().map(millimetres_to_metres).collect();
    Ok(DepthImage { width, height, depth })
}

/// Reads `line` of `scene`'s `episodes.jsonl` and the episode's table and frames.
fn load(
    scene_dir: &Path,
    scene: &str,
    line: EpisodeLine,
    config: &InternNavConfig,
) -> Result<Loaded, InternNavError> {
    let episode = line.episode_index;
    let fail = |message: String| InternNavError::Episode { scene: scene.to_owned(), episode, message };
    let table_error = |e: TableError| fail(e.to_string());
    let setting = config.setting();
    let paths = episode_paths(scene_dir, episode, &setting);
    let instructions: Vec<String> = line
        .tasks
        .first()
        .map(|t| t.split(INSTRUCTION_SEP).map(|i| i.trim().to_owned()).filter(|i| !i.is_empty()).collect())
        .unwrap_or_default();
    if instructions.is_empty() {
        return Err(fail("meta/episodes.jsonl: `tasks[0]` holds no instruction".into()));
    }
    let table = Table::read(&paths.parquet).map_err(table_error)?;
    if table.len() != line.length || table.is_empty() {
        return Err(fail(format!(
            "{}: {} rows; meta/episodes.jsonl says `length` {} (at least 1)",
            paths.parquet.display(),
            table.len(),
            line.length
        )));
    }
    let pose_column = format!("pose.{setting}");
    let mount = config.mount();
    let mut poses = Vec::with_capacity(table.len());
    let mut times = Vec::with_capacity(table.len());
    for row in 0..table.len() {
        let matrix = table.finite_numbers(row, &pose_column, 16).map_err(table_error)?;
        let pose = robot_pose(&matrix, &mount).map_err(|message| {
            table_error(TableError::Value {
                path: paths.parquet.clone(),
                row,
                column: pose_column.clone(),
                message,
            })
        })?;
        poses.push(pose);
        let action = table.int(row, "action").map_err(table_error)?;
        if !(-1..=3).contains(&action) || (row > 0 && action < 0) {
            return Err(table_error(TableError::Value {
                path: paths.parquet.clone(),
                row,
                column: "action".into(),
                message: format!("{action}; expected 0 stop, 1 forward, 2 left, 3 right (−1 at row 0)"),
            }));
        }
        times.push(if table.has_column("timestamp") {
            table.number(row, "timestamp").map_err(table_error)?
        } else {
            row as f64
        });
    }
    // Frames and depth decoded in parallel (rayon's pool), checked in order.
    let decoded: Vec<Result<(RgbImage, DepthImage), String>> = (0..table.len())
        .into_par_iter()
        .map(|k| {
            let rgb_path = paths.rgb.join(frame_name(episode, k, "jpg"));
            let rgb = image::open(&rgb_path).map_err(|e| format!("{}: {e}", rgb_path.display()))?.into_rgb8();
            let depth = read_depth(&paths.depth.join(frame_name(episode, k, "png")))?;
            if depth.width != rgb.width() || depth.height != rgb.height() {
                return Err(format!(
                    "frame {k}: depth is {}x{}, the colour frame {}x{}",
                    depth.width,
                    depth.height,
                    rgb.width(),
                    rgb.height()
                ));
            }
            Ok((rgb, depth))
        })
        .collect();
    let mut steps = Vec::with_capacity(decoded.len());
    for (k, frame) in decoded.into_iter().enumerate() {
        let (rgb, depth) = frame.map_err(fail)?;
        if let Some(first) = steps.first().map(|s: &SourceStep| s.rgb.dimensions())
            && first != rgb.dimensions()
        {
            return Err(fail(format!("frame {k} is {:?}; frame 0 is {first:?}", rgb.dimensions())));
        }
        steps.push(SourceStep { time: times[k] - times[0], pose: poses[k], rgb, depth: Some(depth) });
    }
    Ok(Loaded { scene: scene.to_owned(), episode, instructions, steps })
}

/// The episodes of one scene's `meta/episodes.jsonl`, in file order.
fn episode_lines(scene_dir: &Path) -> Result<Vec<EpisodeLine>, InternNavError> {
    let path = scene_dir.join("meta").join("episodes.jsonl");
    read_episode_lines(&path).map_err(|message| InternNavError::File { path, message })
}

/// The scene directories of `src` (every subdirectory with `meta/episodes.jsonl`), in name order.
fn scenes(src: &Path) -> Result<Vec<(String, PathBuf)>, InternNavError> {
    let fail = |message: String| InternNavError::File { path: src.to_owned(), message };
    let mut scenes: Vec<(String, PathBuf)> = std::fs::read_dir(src)
        .map_err(|e| fail(e.to_string()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.join("meta").join("episodes.jsonl").is_file())
        .filter_map(|p| Some((p.file_name()?.to_str()?.to_owned(), p)))
        .collect();
    scenes.sort();
    if scenes.is_empty() {
        return Err(fail("holds no scene (a directory with meta/episodes.jsonl)".into()));
    }
    Ok(scenes)
}

/// The dataset writer at `out` and its camera, for frames of `source` pixels.
fn create(
    out: &Path,
    config: &InternNavConfig,
    source: [u32; 2],
) -> Result<(DatasetWriter, CameraSpec), InternNavError> {
    let camera =
        resized_camera("front", config.hfov_degrees, source, [config.width, config.height], config.mount());
    let spec = DatasetSpec {
        generator: Generator { name: "span-nav data import internnav".into(), seed: config.occupancy.seed },
        grid: config.grid,
        cameras: vec![camera.clone()],
        trajectory_waypoints: config.waypoints,
        splits: config.splits().names(),
        samples_per_shard: 4096,
    };
    Ok((DatasetWriter::create(out, spec)?, camera))
}

/// Writes `episode`'s frames, depth and occupancy labels and its episodes (one per instruction,
/// or the first), counting them in `summary`.
fn write_episode(
    writer: &mut DatasetWriter,
    camera: &CameraSpec,
    episode: Loaded,
    config: &InternNavConfig,
    summary: &mut ImportSummary,
) -> Result<(), InternNavError> {
    let key = format!("{}-{:06}", episode.scene, episode.episode);
    let source_camera = {
        let (w, h) = episode.steps[0].rgb.dimensions();
        CameraSpec::from_hfov("source", w, h, config.hfov_degrees.to_radians(), config.mount())
    };
    let fail = |message: String| InternNavError::Episode {
        scene: episode.scene.clone(),
        episode: episode.episode,
        message,
    };
    let output = StepOutput {
        camera,
        waypoints: config.waypoints,
        spacing: config.spacing,
        labels: Some(DepthLabels {
            source_camera: &source_camera,
            grid: &config.grid,
            config: &config.occupancy,
        }),
    };
    let steps = write_steps(writer, &key, episode.steps, &output).map_err(|e| match e {
        StepError::Dataset(e) => InternNavError::Dataset(e),
        StepError::Step(message) => fail(message),
    })?;
    summary.frames += steps.len();
    let walk = VlnWalk {
        key: &key,
        scene: &episode.scene,
        instructions: &episode.instructions,
        first_only: config.first_instruction_only,
        steps,
    };
    add_vln_episodes(writer, walk, config.splits(), summary)?;
    Ok(())
}

/// Imports the InternData-N1 scenes under `src` into a new dataset at `out`. A bad episode is an
/// error naming its scene, file, row and column, or, with `skip_bad`, a skip counted in the
/// summary.
pub fn import(
    src: &Path,
    out: &Path,
    config: &InternNavConfig,
    skip_bad: bool,
) -> Result<ImportSummary, InternNavError> {
    config.validate().map_err(|e| InternNavError::File { path: out.to_owned(), message: e.to_string() })?;
    let mut summary = ImportSummary::default();
    let mut output: Option<(DatasetWriter, CameraSpec, [u32; 2])> = None;
    for (scene, dir) in scenes(src)? {
        for line in episode_lines(&dir)? {
            let episode = load(&dir, &scene, line, config).and_then(|loaded| {
                let size = loaded.steps[0].rgb.dimensions();
                match &output {
                    Some((_, _, first)) if *first != [size.0, size.1] => Err(InternNavError::Episode {
                        scene: scene.clone(),
                        episode: loaded.episode,
                        message: format!("frames are {size:?}; the dataset's first frames were {first:?}"),
                    }),
                    _ => Ok(loaded),
                }
            });
            let episode = match episode {
                Ok(episode) => episode,
                Err(InternNavError::Episode { scene, episode, message }) if skip_bad => {
                    summary.skipped.push((format!("{scene} episode {episode}"), message));
                    continue;
                }
                Err(e) => return Err(e),
            };
            let (writer, camera, _) = match &mut output {
                Some(output) => output,
                None => {
                    let (w, h) = episode.steps[0].rgb.dimensions();
                    let (writer, camera) = create(out, config, [w, h])?;
                    output.insert((writer, camera, [w, h]))
                }
            };
            write_episode(writer, camera, episode, config, &mut summary)?;
        }
    }
    let Some((writer, _, _)) = output else {
        return Err(InternNavError::File { path: src.to_owned(), message: summary.nothing_imported() });
    };
    writer.finish()?;
    Ok(summary)
}

/// One episode of an InternNav scene, for [`write_source`].
#[derive(Debug, Clone)]
pub struct SourceEpisode {
    pub index: i64,
    /// Joined by `<INSTRUCTION_SEP>` into `tasks[0]`.
    pub instructions: Vec<String>,
    /// The robot's pose at each frame, in the episode's start frame.
    pub poses: Vec<Pose2>,
    /// Seconds.
    pub times: Vec<f64>,
    /// The action that led to each frame (−1 at the first).
    pub actions: Vec<i32>,
    pub frames: Vec<RgbImage>,
    /// Metres along the optical axis; 0 or `+∞` for no return.
    pub depth: Vec<DepthImage>,
}

/// Writes `episodes` as scene `scene` under `dir` in InternNav's layout for `config`'s camera
/// variant: `meta/{info.json, episodes.jsonl, tasks.jsonl}`, the parquet table (`action`,
/// `pose.{S}` as camera-to-world `[4, 4]` float32 with OpenCV axes, `timestamp`, the indices),
/// JPEG frames and 16-bit millimetre depth PNGs. For tests, benches and trying the importer.
pub fn write_source(
    dir: &Path,
    scene: &str,
    episodes: &[SourceEpisode],
    config: &InternNavConfig,
) -> Result<(), String> {
    let root = dir.join(scene);
    let setting = config.setting();
    let mount = config.mount();
    std::fs::create_dir_all(root.join("meta")).map_err(|e| e.to_string())?;
    let (mut lines, mut tasks, mut frames_total) = (Vec::new(), Vec::new(), 0);
    for episode in episodes {
        let n = episode.poses.len();
        let paths = episode_paths(&root, episode.index, &setting);
        for d in [paths.parquet.parent().expect("in a chunk"), &paths.rgb, &paths.depth] {
            std::fs::create_dir_all(d).map_err(|e| e.to_string())?;
        }
        let matrix = |p: &Pose2| {
            let m = camera_pose(*p, &mount);
            (0..4).map(|i| (0..4).map(|j| m[4 * i + j] as f32).collect()).collect()
        };
        let index = |v: i64| Column::Int64(vec![v; n]);
        write_table(
            &paths.parquet,
            &[
                ("action", Column::Int32(episode.actions.clone())),
                (
                    &format!("pose.{setting}"),
                    Column::Float32Matrices(episode.poses.iter().map(matrix).collect()),
                ),
                (&format!("goal.{setting}"), Column::Int32Lists(vec![vec![-1, -1]; n])),
                (&format!("relative_goal_frame_id.{setting}"), Column::Int32(vec![-1; n])),
                ("timestamp", Column::Float32(episode.times.iter().map(|&t| t as f32).collect())),
                ("frame_index", Column::Int64((0..n as i64).collect())),
                ("episode_index", index(episode.index)),
                ("index", Column::Int64((0..n as i64).map(|k| frames_total + k).collect())),
                ("task_index", index(episode.index)),
            ],
        )
        .map_err(|e| e.to_string())?;
        for (k, (frame, depth)) in episode.frames.iter().zip(&episode.depth).enumerate() {
            frame.save(paths.rgb.join(frame_name(episode.index, k, "jpg"))).map_err(|e| e.to_string())?;
            // 0 and `+∞` are no return; the stored form is the dataset's (0 mm).
            let millimetres = depth
                .depth
                .iter()
                .map(|&d| metres_to_millimetres(if d == 0.0 { f32::INFINITY } else { d }))
                .collect::<Option<Vec<u16>>>()
                .ok_or_else(|| format!("episode {}: frame {k}: depth must be metres ≥ 0", episode.index))?;
            let png = image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_raw(
                depth.width,
                depth.height,
                millimetres,
            )
            .ok_or("a depth image holds width · height values")?;
            png.save(paths.depth.join(frame_name(episode.index, k, "png"))).map_err(|e| e.to_string())?;
        }
        let task = episode.instructions.join(INSTRUCTION_SEP);
        lines.push(
            serde_json::json!({"episode_index": episode.index, "tasks": [task], "length": n}).to_string(),
        );
        tasks.push(serde_json::json!({"task_index": episode.index, "task": task}).to_string());
        frames_total += n as i64;
    }
    let info = serde_json::json!({
        "codebase_version": "v2.1", "total_episodes": episodes.len(), "total_frames": frames_total,
        "chunks_size": CHUNK, "fps": 30, "total_videos": 0,
        "data_path": "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet",
    });
    let write = |name: &str, text: String| {
        std::fs::write(root.join("meta").join(name), text).map_err(|e| e.to_string())
    };
    write("info.json", serde_json::to_string_pretty(&info).map_err(|e| e.to_string())?)?;
    write("episodes.jsonl", lines.join("\n") + "\n")?;
    write("tasks.jsonl", tasks.join("\n") + "\n")
}

/// Writes the episodes of the dataset at `dataset` (the generator's, say) under `dir` in
/// InternNav's layout for `config`'s camera variant, one scene per scene id, with their poses,
/// times, first camera's frames and depth (the camera must be the variant's: `config`'s height,
/// pitch and field of view); returns the episodes in the order the importer reads them back (the
/// scenes by name, each in dataset order). What the importer's round-trip tests and bench start
/// from.
pub fn export_dataset(
    dataset: &Path,
    dir: &Path,
    config: &InternNavConfig,
) -> Result<Vec<EpisodeRecord>, String> {
    let dataset = crate::dataset::Dataset::open(dataset).map_err(|e| e.to_string())?;
    let camera = dataset.manifest().cameras.first().ok_or("the dataset has no camera")?.clone();
    let mut by_scene: std::collections::BTreeMap<String, Vec<EpisodeRecord>> = Default::default();
    for episode in dataset.episodes().map_err(|e| e.to_string())? {
        let episode = episode.map_err(|e| e.to_string())?;
        by_scene.entry(episode.scene_id.clone()).or_default().push(episode);
    }
    let mut order = Vec::new();
    for (scene, episodes) in by_scene {
        let mut source = Vec::with_capacity(episodes.len());
        for (index, e) in episodes.iter().enumerate() {
            let mut frames = Vec::with_capacity(e.steps.len());
            let mut depth = Vec::with_capacity(e.steps.len());
            for step in &e.steps {
                frames.push(dataset.load_step_frames(step).map_err(|e| e.to_string())?.swap_remove(0));
                let metres = dataset.read_step_depth(step).map_err(|e| e.to_string())?.swap_remove(0);
                depth.push(DepthImage { width: camera.width, height: camera.height, depth: metres });
            }
            source.push(SourceEpisode {
                index: index as i64,
                instructions: vec![e.instruction.clone()],
                poses: e.steps.iter().map(|s| s.pose).collect(),
                times: e.steps.iter().map(|s| s.time).collect(),
                actions: (0..e.steps.len()).map(|k| if k == 0 { -1 } else { 1 }).collect(),
                frames,
                depth,
            });
        }
        write_source(dir, &scene, &source, config)?;
        order.extend(episodes);
    }
    Ok(order)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn camera_poses_read_back_as_the_robot_pose() {
        let mount = CameraMount { z: 1.25, pitch: 30f64.to_radians(), ..CameraMount::default() };
        let pose = Pose2 { x: 1.5, y: -0.75, yaw: 2.5 };
        let m = camera_pose(pose, &mount);
        let back = robot_pose(&m, &mount).unwrap();
        assert!(
            (back.x - 1.5).abs() < 1e-12 && (back.y + 0.75).abs() < 1e-12 && (back.yaw - 2.5).abs() < 1e-12
        );
        // InternNav's own frame 0 of a 60 cm, 30° camera (a robot at the origin, heading +x).
        let mount60 = CameraMount { z: 0.6, pitch: 30f64.to_radians(), ..CameraMount::default() };
        let theirs = [0.0, -0.5, 0.866, 0.0, -1.0, 0.0, 0.0, 0.0, 0.0, -0.866, -0.5, 0.6, 0.0, 0.0, 0.0, 1.0];
        let m = camera_pose(Pose2::default(), &mount60);
        assert!(m.iter().zip(theirs).all(|(a, b)| (a - b).abs() < 1e-3), "{m:?}");
        // A camera of another pitch, a roll, or no rotation at all are refused.
        let e = robot_pose(&m, &CameraMount { z: 0.6, ..CameraMount::default() }).unwrap_err();
        assert!(e.contains("the camera is pitched 30.00°") && e.contains("names a camera pitched 0°"), "{e}");
        let level = camera_pose(pose, &CameraMount { z: 1.25, ..CameraMount::default() });
        assert!(robot_pose(&level, &mount).unwrap_err().contains("names a camera pitched 30°"));
        let mut scaled = m;
        scaled[2] *= 2.0;
        assert!(robot_pose(&scaled, &mount60).unwrap_err().contains("determinant"));
    }

    #[test]
    fn bad_config_values_name_their_key() {
        let c = InternNavConfig { camera_pitch_deg: 90, ..InternNavConfig::default() };
        assert_eq!(c.validate().unwrap_err().key, "camera_pitch_deg");
        assert_eq!(InternNavConfig::default().setting(), "125cm_30deg");
    }
}
