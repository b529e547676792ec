//! `DatasetWriter`: writes a dataset into a hidden staging directory and renames it into place
//! only when `finish` succeeds, so an interrupted write never leaves a directory that opens as
//! a dataset.

use std::collections::{BTreeMap, HashSet};
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use image::RgbImage;
use image::codecs::png::{CompressionType, FilterType, PngEncoder};

use super::depth::{DEPTH_DIR, encode_millimetres, encode_png};
use super::error::{DatasetError, Location};
use super::manifest::{Counts, FORMAT_NAME, FORMAT_VERSION, Generator, Manifest, PoseSource, SplitCounts};
use super::reader::Dataset;
use super::records::{EpisodeRecord, QaRecord, Record, RecordRules, is_relative_inside, is_safe_name};
use super::shard::ShardSetWriter;
use super::{EPISODES_FILE, FRAMES_DIR, MANIFEST_FILE, QA_FILE};
use crate::camera::{CameraSpec, validate_cameras};
use crate::config::Validate;
use crate::grid::GridSpec;
use crate::occupancy::OccupancyGrid;

/// Everything a new dataset's manifest holds apart from its counts.
#[derive(Debug, Clone, PartialEq)]
pub struct DatasetSpec {
    pub generator: Generator,
    pub grid: GridSpec,
    pub cameras: Vec<CameraSpec>,
    /// `M`: waypoints in every ground-truth trajectory.
    pub trajectory_waypoints: usize,
    /// Split names records may use, such as `train`, `val`, `test`.
    pub splits: Vec<String>,
    /// Occupancy samples per shard file before a new shard starts.
    pub samples_per_shard: u64,
}

/// A JSON Lines file being written, with its line count.
struct LinesOut {
    path: PathBuf,
    out: BufWriter<File>,
    lines: usize,
}

impl LinesOut {
    fn create(staging: &Path, name: &str, target: &Path) -> Result<Self, DatasetError> {
        let file = File::create(staging.join(name)).map_err(|e| DatasetError::io(target.join(name), e))?;
        Ok(Self { path: target.join(name), out: BufWriter::new(file), lines: 0 })
    }

    fn write<T: Record>(&mut self, record: &T) -> Result<(), DatasetError> {
        let line = serde_json::to_string(record).map_err(|e| {
            DatasetError::invalid(&self.path, Location::Line(self.lines + 1), format!("cannot encode: {e}"))
        })?;
        writeln!(self.out, "{line}").map_err(|e| DatasetError::io(&self.path, e))?;
        self.lines += 1;
        Ok(())
    }

    fn finish(self) -> Result<(), DatasetError> {
        let file = self.out.into_inner().map_err(|e| DatasetError::io(&self.path, e.into_error()))?;
        file.sync_all().map_err(|e| DatasetError::io(&self.path, e))
    }
}

/// The files a writer appends to until `finish` closes them.
struct OpenFiles {
    episodes: LinesOut,
    qa: LinesOut,
    occupancy: ShardSetWriter,
}

/// Writes a dataset (format version 2). Frames and depth may be written from several threads
/// (`write_frame` and `write_depth` take `&self`); records and occupancy are appended in order.
pub struct DatasetWriter {
    target: PathBuf,
    staging: PathBuf,
    spec: DatasetSpec,
    /// Checks for new records; `occupancy_samples` follows the samples written so far.
    rules: RecordRules,
    /// `Some` until `finish` takes it.
    files: Option<OpenFiles>,
    ids: HashSet<String>,
    counts: Counts,
    splits: BTreeMap<String, SplitCounts>,
    frames: AtomicU64,
    /// Depth files written or copied.
    depth: AtomicU64,
    /// The manifest's `poses`.
    poses: PoseSource,
}

impl DatasetWriter {
    /// Starts a dataset that will appear at `target` when [`DatasetWriter::finish`] succeeds.
    /// `target` must not exist yet.
    pub fn create(target: &Path, spec: DatasetSpec) -> Result<Self, DatasetError> {
        let invalid = |message: String| DatasetError::invalid(target, Location::File, message);
        spec.grid.validate().map_err(|e| invalid(e.within("grid").to_string()))?;
        validate_cameras(&spec.cameras).map_err(|e| invalid(e.to_string()))?;
        if spec.trajectory_waypoints == 0 {
            return Err(invalid("trajectory_waypoints must be at least 1".into()));
        }
        if spec.splits.is_empty() || spec.splits.iter().any(|s| !is_safe_name(s)) {
            return Err(invalid(format!("split names {:?} must be non-empty [A-Za-z0-9_-.]", spec.splits)));
        }
        if target.exists() {
            return Err(invalid("already exists; remove it or write elsewhere".into()));
        }
        let name =
            target.file_name().and_then(|n| n.to_str()).ok_or_else(|| invalid("has no file name".into()))?;
        let parent = match target.parent() {
            Some(p) if !p.as_os_str().is_empty() => p.to_owned(),
            _ => PathBuf::from("."),
        };
        std::fs::create_dir_all(&parent).map_err(|e| DatasetError::io(&parent, e))?;
        crate::durable::remove_stale_partials(&parent, name).map_err(|e| DatasetError::io(&parent, e))?;
        let staging = parent.join(format!(".{name}.partial-{}", std::process::id()));
        if staging.exists() {
            std::fs::remove_dir_all(&staging).map_err(|e| DatasetError::io(&staging, e))?;
        }
        std::fs::create_dir_all(staging.join(FRAMES_DIR)).map_err(|e| DatasetError::io(&staging, e))?;
        let files = OpenFiles {
            episodes: LinesOut::create(&staging, EPISODES_FILE, target)?,
            qa: LinesOut::create(&staging, QA_FILE, target)?,
            occupancy: ShardSetWriter::create(&staging, spec.grid, spec.samples_per_shard)?,
        };
        let rules = RecordRules {
            root: staging.clone(),
            cameras: spec.cameras.len(),
            depth: true,
            waypoints: spec.trajectory_waypoints,
            splits: spec.splits.clone(),
            occupancy_samples: 0,
        };
        Ok(Self {
            files: Some(files),
            rules,
            splits: spec.splits.iter().map(|s| (s.clone(), SplitCounts::default())).collect(),
            target: target.to_owned(),
            staging,
            spec,
            ids: HashSet::new(),
            counts: Counts::default(),
            frames: AtomicU64::new(0),
            depth: AtomicU64::new(0),
            poses: PoseSource::Recorded,
        })
    }

    /// Relative path of the frame of `camera` (a valid index) at `step` of `key`.
    fn frame_path(&self, key: &str, step: usize, camera: usize) -> String {
        format!("{FRAMES_DIR}/{key}/{step:05}_{}.png", self.spec.cameras[camera].name)
    }

    /// Checks a frame or depth key and a camera index; returns the camera.
    fn camera_for(&self, kind: &str, key: &str, camera: usize) -> Result<&CameraSpec, DatasetError> {
        let invalid = |message: String| DatasetError::invalid(&self.target, Location::File, message);
        if !is_safe_name(key) {
            return Err(invalid(format!("{kind} key {key:?} is not [A-Za-z0-9_-.]")));
        }
        self.spec.cameras.get(camera).ok_or_else(|| {
            invalid(format!("camera {camera} does not exist ({} cameras)", self.spec.cameras.len()))
        })
    }

    /// Writes `bytes` to `relative` inside the staging directory (creating its directory).
    fn write_file(&self, relative: &str, bytes: &[u8]) -> Result<(), DatasetError> {
        let path = self.staging.join(relative);
        let io = |e| DatasetError::io(self.target.join(relative), e);
        std::fs::create_dir_all(path.parent().expect("a file path inside the dataset has a parent"))
            .map_err(io)?;
        std::fs::write(&path, bytes).map_err(io)
    }

    /// Writes one depth image and returns its path relative to the dataset
    /// (`depth/<key>/<step:05>_<camera>.png`), for a step record's `depth`.
    ///
    /// `depth` is metres along `camera`'s optical axis, row-major, `width · height` values;
    /// `f32::INFINITY` means no surface within range. It is stored as 16-bit grey PNG in
    /// millimetres, rounded (0 = no surface; finite depths from 65.5345 m on saturate at 65535).
    /// NaN, negative values and `-∞` are refused.
    pub fn write_depth(
        &self,
        key: &str,
        step: usize,
        camera: usize,
        depth: &[f32],
    ) -> Result<String, DatasetError> {
        let spec = self.camera_for("depth", key, camera)?;
        let relative = format!("{DEPTH_DIR}/{key}/{step:05}_{}.png", spec.name);
        let invalid =
            |message: String| DatasetError::invalid(self.target.join(&relative), Location::File, message);
        let (width, height) = (spec.width as usize, spec.height as usize);
        if depth.len() != width * height {
            return Err(invalid(format!(
                "{} depth values; camera {:?} is {width}x{height} = {} pixels",
                depth.len(),
                spec.name,
                width * height
            )));
        }
        let millimetres = encode_millimetres(depth, width).map_err(invalid)?;
        let bytes = encode_png(spec.width, spec.height, millimetres).map_err(invalid)?;
        self.write_file(&relative, &bytes)?;
        self.depth.fetch_add(1, Ordering::Relaxed);
        Ok(relative)
    }

    /// Writes one RGB frame as PNG and returns its path relative to the dataset, for a record's
    /// `frames`. The image must have the camera's size.
    pub fn write_frame(
        &self,
        key: &str,
        step: usize,
        camera: usize,
        image: &RgbImage,
    ) -> Result<String, DatasetError> {
        let invalid = |message: String| DatasetError::invalid(&self.target, Location::File, message);
        let spec = self.camera_for("frame", key, camera)?;
        let relative = self.frame_path(key, step, camera);
        if image.dimensions() != (spec.width, spec.height) {
            return Err(invalid(format!(
                "{relative}: image is {:?}, camera {:?} is {}x{}",
                image.dimensions(),
                spec.name,
                spec.width,
                spec.height
            )));
        }
        let path = self.staging.join(&relative);
        let dir = path.parent().expect("frame path has a parent");
        std::fs::create_dir_all(dir).map_err(|e| DatasetError::io(self.target.join(&relative), e))?;
        let file = File::create(&path).map_err(|e| DatasetError::io(self.target.join(&relative), e))?;
        let encoder =
            PngEncoder::new_with_quality(BufWriter::new(file), CompressionType::Fast, FilterType::Adaptive);
        image
            .write_with_encoder(encoder)
            .map_err(|e| invalid(format!("{relative}: cannot encode PNG: {e}")))?;
        self.frames.fetch_add(1, Ordering::Relaxed);
        Ok(relative)
    }

    /// Copies the file `relative` of `source` (a frame or depth image, by its path relative to
    /// that dataset) to the same relative path here, as a hard link where the file system allows
    /// one, counts it in `count` and returns the path. A file already copied is not copied or
    /// counted again.
    fn copy_file(&self, source: &Dataset, relative: &str, count: &AtomicU64) -> Result<String, DatasetError> {
        let from = source.root().join(relative);
        if !is_relative_inside(relative) {
            return Err(DatasetError::invalid(
                &from,
                Location::File,
                "is not a relative path inside the dataset",
            ));
        }
        let to = self.staging.join(relative);
        if to.is_file() {
            return Ok(relative.to_owned());
        }
        let dir = to.parent().expect("a relative path inside the dataset has a parent");
        std::fs::create_dir_all(dir).map_err(|e| DatasetError::io(self.target.join(relative), e))?;
        if std::fs::hard_link(&from, &to).is_err() {
            std::fs::copy(&from, &to).map_err(|e| DatasetError::io(&from, e))?;
        }
        count.fetch_add(1, Ordering::Relaxed);
        Ok(relative.to_owned())
    }

    /// Appends every episode and QA record of `source`, with their frames and depth images (at
    /// the same relative paths) and occupancy samples (renumbered). `source` may be of either
    /// readable format version (a version-1 source has no depth), must have this dataset's grid,
    /// cameras and trajectory waypoints, and its records' splits and ids must be new here: this
    /// is how datasets are aggregated (for example a DAgger round's episodes onto the data they
    /// were collected with).
    pub fn append(&mut self, source: &Dataset) -> Result<(), DatasetError> {
        let m = source.manifest();
        let mismatch = |what: &str| {
            DatasetError::invalid(
                source.root().join(super::MANIFEST_FILE),
                Location::File,
                format!("its {what} differs from the dataset being written ({})", self.target.display()),
            )
        };
        if m.grid != self.spec.grid {
            return Err(mismatch("grid"));
        }
        if m.cameras != self.spec.cameras {
            return Err(mismatch("cameras"));
        }
        if m.trajectory_waypoints != self.spec.trajectory_waypoints {
            return Err(mismatch("`trajectory_waypoints`"));
        }
        for record in source.episodes()? {
            let mut episode = record?;
            for step in &mut episode.steps {
                for frame in &mut step.frames {
                    *frame = self.copy_file(source, frame, &self.frames)?;
                }
                for depth in &mut step.depth {
                    *depth = self.copy_file(source, depth, &self.depth)?;
                }
                if let Some(sample) = step.occupancy {
                    step.occupancy = Some(self.add_occupancy(&source.occupancy(sample)?)?);
                }
            }
            self.add_episode(&episode)?;
        }
        for record in source.qa()? {
            let mut qa = record?;
            for frame in &mut qa.frames {
                *frame = self.copy_file(source, frame, &self.frames)?;
            }
            self.add_qa(&qa)?;
        }
        Ok(())
    }

    /// Records in the manifest where the poses come from ([`PoseSource::Recorded`] unless set).
    pub fn set_pose_source(&mut self, poses: PoseSource) {
        self.poses = poses;
    }

    /// Appends an occupancy grid; returns the sample index for a step's `occupancy`.
    pub fn add_occupancy(&mut self, grid: &OccupancyGrid) -> Result<u64, DatasetError> {
        let sample = self.files_mut().occupancy.append(grid)?;
        self.rules.occupancy_samples = sample + 1;
        Ok(sample)
    }

    fn files(&self) -> &OpenFiles {
        self.files.as_ref().expect("only finish closes the files")
    }

    fn files_mut(&mut self) -> &mut OpenFiles {
        self.files.as_mut().expect("only finish closes the files")
    }

    fn check<T: Record>(&self, record: &T, file: &LinesOut, id: &str) -> Result<(), DatasetError> {
        let mut problems = record.problems(&self.rules);
        if self.ids.contains(id) {
            problems.push(format!("id {id:?} was already written"));
        }
        if problems.is_empty() {
            Ok(())
        } else {
            Err(DatasetError::invalid(&file.path, Location::Line(file.lines + 1), problems.join("; ")))
        }
    }

    /// Checks and appends an episode. Its frames, depth and occupancy must have been written
    /// first.
    pub fn add_episode(&mut self, episode: &EpisodeRecord) -> Result<(), DatasetError> {
        self.check(episode, &self.files().episodes, &episode.episode_id)?;
        self.files_mut().episodes.write(episode)?;
        let steps = episode.steps.len() as u64;
        let split = self.splits.get_mut(&episode.split).expect("checked");
        split.episodes += 1;
        split.steps += steps;
        self.counts.episodes += 1;
        self.counts.steps += steps;
        self.ids.insert(episode.episode_id.clone());
        Ok(())
    }

    /// Checks and appends a QA sample. Its frames must have been written first.
    pub fn add_qa(&mut self, qa: &QaRecord) -> Result<(), DatasetError> {
        self.check(qa, &self.files().qa, &qa.qa_id)?;
        self.files_mut().qa.write(qa)?;
        self.splits.get_mut(&qa.split).expect("checked").qa += 1;
        self.counts.qa += 1;
        self.ids.insert(qa.qa_id.clone());
        Ok(())
    }

    /// Flushes all files, writes the manifest and renames the dataset into place.
    pub fn finish(mut self) -> Result<Manifest, DatasetError> {
        let files = self.files.take().expect("only finish closes the files");
        self.counts.occupancy_samples = files.occupancy.count();
        let occupancy = files.occupancy.finish()?;
        files.episodes.finish()?;
        files.qa.finish()?;
        self.counts.frames = self.frames.load(Ordering::Relaxed);
        self.counts.depth = self.depth.load(Ordering::Relaxed);
        let manifest = Manifest {
            format: FORMAT_NAME.to_owned(),
            version: FORMAT_VERSION,
            generator: self.spec.generator.clone(),
            grid: self.spec.grid,
            cameras: self.spec.cameras.clone(),
            trajectory_waypoints: self.spec.trajectory_waypoints,
            counts: self.counts,
            splits: std::mem::take(&mut self.splits),
            occupancy,
            poses: self.poses,
        };
        let manifest_path = self.staging.join(MANIFEST_FILE);
        let text = serde_json::to_string_pretty(&manifest).expect("a manifest always encodes");
        let io = |e| DatasetError::io(self.target.join(MANIFEST_FILE), e);
        let mut file = File::create(&manifest_path).map_err(io)?;
        file.write_all(text.as_bytes()).and_then(|()| file.write_all(b"\n")).map_err(io)?;
        file.sync_all().map_err(io)?;
        if self.target.exists() {
            return Err(DatasetError::invalid(
                &self.target,
                Location::File,
                "appeared while writing; not replaced",
            ));
        }
        std::fs::rename(&self.staging, &self.target).map_err(|e| DatasetError::io(&self.target, e))?;
        Ok(manifest)
    }
}

impl Drop for DatasetWriter {
    /// An unfinished dataset is removed; a finished one was renamed away from `staging`.
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.staging);
    }
}
