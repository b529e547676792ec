//! `Dataset`: opens a dataset, checking it on open, and reads it as streams and by sample index.

use std::fs::File;
use std::io::{BufRead, BufReader, Lines};
use std::marker::PhantomData;
use std::path::{Path, PathBuf};

use image::RgbImage;
use rayon::prelude::*;

use super::error::{DatasetError, Location};
use super::manifest::Manifest;
use super::records::{EpisodeRecord, QaRecord, Record, RecordRules, StepRecord, is_relative_inside};
use super::shard::OccupancyStore;
use super::{EPISODES_FILE, MANIFEST_FILE, QA_FILE};
use crate::occupancy::OccupancyGrid;

/// An open dataset. Cheap to share across threads: reads take `&self`.
#[derive(Debug)]
pub struct Dataset {
    root: PathBuf,
    manifest: Manifest,
    rules: RecordRules,
    occupancy: OccupancyStore,
}

impl Dataset {
    /// Opens `root`, checking the manifest (format, version 1 or 2, grid, cameras, counts), the
    /// occupancy index and shard headers, and that every index entry lies inside its shard.
    /// Records are checked as they are read.
    pub fn open(root: &Path) -> Result<Self, DatasetError> {
        let manifest = Manifest::load(&root.join(MANIFEST_FILE))?;
        let occupancy = OccupancyStore::open(root, &manifest).map_err(|mut problems| problems.remove(0))?;
        let mut first = None;
        occupancy.check_entries(&mut |e| {
            first = Some(e);
            false
        });
        if let Some(e) = first {
            return Err(e);
        }
        for name in [EPISODES_FILE, QA_FILE] {
            let path = root.join(name);
            if !path.is_file() {
                return Err(DatasetError::invalid(path, Location::File, "is missing"));
            }
        }
        let rules = RecordRules::new(root, &manifest);
        Ok(Self { root: root.to_owned(), manifest, rules, occupancy })
    }

    pub fn root(&self) -> &Path {
        &self.root
    }

    pub fn manifest(&self) -> &Manifest {
        &self.manifest
    }

    /// Streams `episodes.jsonl`, one checked record at a time.
    pub fn episodes(&self) -> Result<RecordReader<EpisodeRecord>, DatasetError> {
        RecordReader::open(&self.root.join(EPISODES_FILE), self.rules.clone())
    }

    /// Streams `qa.jsonl`, one checked record at a time.
    pub fn qa(&self) -> Result<RecordReader<QaRecord>, DatasetError> {
        RecordReader::open(&self.root.join(QA_FILE), self.rules.clone())
    }

    /// Reads occupancy sample `sample`.
    pub fn occupancy(&self, sample: u64) -> Result<OccupancyGrid, DatasetError> {
        self.occupancy.read(sample)
    }

    /// Reads several occupancy samples in parallel.
    pub fn occupancy_batch(&self, samples: &[u64]) -> Result<Vec<OccupancyGrid>, DatasetError> {
        samples.par_iter().map(|&s| self.occupancy.read(s)).collect()
    }

    /// Reads occupancy samples in parallel straight into a dense `[batch, Z, X, Y]` buffer of
    /// 0.0 / 1.0 (the tensor layout), `out.len() == samples.len() · Z · X · Y`.
    pub fn occupancy_dense_batch(&self, samples: &[u64], out: &mut [f32]) -> Result<(), DatasetError> {
        let per_sample = self.manifest.grid.voxel_count();
        if out.len() != samples.len() * per_sample {
            return Err(DatasetError::invalid(
                &self.root,
                Location::File,
                format!(
                    "dense batch buffer holds {} values; {} samples of {per_sample} need {}",
                    out.len(),
                    samples.len(),
                    samples.len() * per_sample
                ),
            ));
        }
        out.par_chunks_mut(per_sample).zip(samples).try_for_each(|(chunk, &sample)| {
            let grid = self.occupancy.read(sample)?;
            grid.write_dense(chunk).expect("chunk sized from the manifest's grid");
            Ok(())
        })
    }

    /// Loads a step's frames, one per camera in the manifest's order (`load_frame` each).
    pub fn load_step_frames(&self, step: &StepRecord) -> Result<Vec<RgbImage>, DatasetError> {
        step.frames.iter().enumerate().map(|(camera, frame)| self.load_frame(frame, camera)).collect()
    }

    /// Reads a step's depth images, one per camera in the manifest's order (`read_depth` each);
    /// empty when the step has no depth.
    pub fn read_step_depth(&self, step: &StepRecord) -> Result<Vec<Vec<f32>>, DatasetError> {
        step.depth.iter().enumerate().map(|(camera, depth)| self.read_depth(depth, camera)).collect()
    }

    /// Reads a depth image referenced by a record (a path relative to the dataset) as metres
    /// along camera `camera`'s optical axis, row-major (`width · height` values), with
    /// `f32::INFINITY` where no surface is within range. Checks the file is a 16-bit grey PNG of
    /// the camera's size. Values are whole millimetres (65.535 m for anything that far or
    /// farther).
    pub fn read_depth(&self, relative: &str, camera: usize) -> Result<Vec<f32>, DatasetError> {
        let path = self.root.join(relative);
        let invalid = |message: String| DatasetError::invalid(&path, Location::File, message);
        if !is_relative_inside(relative) {
            return Err(invalid("is not a relative path inside the dataset".into()));
        }
        let Some(spec) = self.manifest.cameras.get(camera) else {
            return Err(invalid(format!("camera {camera} does not exist")));
        };
        super::depth::read_metres(&path, spec).map_err(invalid)
    }

    /// Loads a frame referenced by a record and checks it has camera `camera`'s size.
    pub fn load_frame(&self, frame: &str, camera: usize) -> Result<RgbImage, DatasetError> {
        let path = self.root.join(frame);
        let invalid = |message: String| DatasetError::invalid(&path, Location::File, message);
        if !is_relative_inside(frame) {
            return Err(invalid("is not a relative path inside the dataset".into()));
        }
        let Some(spec) = self.manifest.cameras.get(camera) else {
            return Err(invalid(format!("camera {camera} does not exist")));
        };
        let image = image::open(&path).map_err(|e| invalid(format!("cannot decode: {e}")))?.into_rgb8();
        if image.dimensions() != (spec.width, spec.height) {
            return Err(invalid(format!(
                "image is {:?}; camera {:?} is {}x{}",
                image.dimensions(),
                spec.name,
                spec.width,
                spec.height
            )));
        }
        Ok(image)
    }
}

/// Streams a JSON Lines file of records, checking each. Yields `Err` for a malformed or
/// invalid line and goes on with the next; stops after an I/O error. Blank lines are skipped.
pub struct RecordReader<T> {
    rules: RecordRules,
    path: PathBuf,
    lines: Lines<BufReader<File>>,
    line: usize,
    failed: bool,
    record: PhantomData<T>,
}

impl<T: Record> RecordReader<T> {
    pub(crate) fn open(path: &Path, rules: RecordRules) -> Result<Self, DatasetError> {
        let file = File::open(path).map_err(|e| DatasetError::io(path, e))?;
        let lines = BufReader::new(file).lines();
        Ok(Self { rules, path: path.to_owned(), lines, line: 0, failed: false, record: PhantomData })
    }

    /// 1-based number of the line read last.
    pub fn line(&self) -> usize {
        self.line
    }
}

impl<T: Record> RecordReader<T> {
    /// The next record that parsed, with its problems (empty when valid); `Err` for a line that
    /// does not parse or cannot be read.
    pub(crate) fn next_with_problems(&mut self) -> Option<Result<(T, Vec<String>), DatasetError>> {
        if self.failed {
            return None;
        }
        loop {
            let text = match self.lines.next()? {
                Ok(text) => text,
                Err(source) => {
                    self.failed = true;
                    let at = Location::Line(self.line + 1);
                    return Some(Err(DatasetError::Io { path: self.path.clone(), at, source }));
                }
            };
            self.line += 1;
            if text.trim().is_empty() {
                continue;
            }
            return Some(match serde_json::from_str::<T>(&text) {
                Ok(record) => {
                    let problems = record.problems(&self.rules);
                    Ok((record, problems))
                }
                Err(e) => Err(self.error(format!("malformed record: {e}"))),
            });
        }
    }

    /// An error at the line read last.
    pub(crate) fn error(&self, message: String) -> DatasetError {
        DatasetError::invalid(&self.path, Location::Line(self.line), message)
    }
}

impl<T: Record> Iterator for RecordReader<T> {
    type Item = Result<T, DatasetError>;

    fn next(&mut self) -> Option<Self::Item> {
        Some(match self.next_with_problems()? {
            Ok((record, problems)) if problems.is_empty() => Ok(record),
            Ok((_, problems)) => Err(self.error(problems.join("; "))),
            Err(e) => Err(e),
        })
    }
}
