//! `validate`: checks a whole dataset and reports every problem, not just the first.

use std::collections::{BTreeMap, HashSet};
use std::path::Path;

use rayon::prelude::*;

use super::depth::{DEPTH_DIR, check_header};
use super::error::{DatasetError, Location};
use super::manifest::{Counts, Manifest, SplitCounts};
use super::reader::RecordReader;
use super::records::{EpisodeRecord, QaRecord, Record, RecordRules, is_relative_inside};
use super::shard::OccupancyStore;
use super::{EPISODES_FILE, FRAMES_DIR, MANIFEST_FILE, QA_FILE};

/// Checks every part of the dataset at `root` (manifest, occupancy index, shard headers, every
/// sample's range and checksum, every record, every referenced frame and its size, every
/// referenced depth image's size and type, and the manifest's counts) and returns all problems
/// found; empty means valid.
pub fn validate(root: &Path) -> Vec<DatasetError> {
    let manifest = match Manifest::load(&root.join(MANIFEST_FILE)) {
        Ok(manifest) => manifest,
        Err(e) => return vec![e],
    };
    let mut problems = check_occupancy(root, &manifest);
    let rules = RecordRules::new(root, &manifest);
    let mut tally = Tally::default();
    let mut ids = HashSet::new();
    check_records::<EpisodeRecord>(root, &rules, EPISODES_FILE, &mut problems, |episode, at, problems| {
        if !ids.insert(episode.episode_id.clone()) {
            problems.push(DatasetError::invalid(
                root.join(EPISODES_FILE),
                at,
                format!("duplicate episode_id {:?}", episode.episode_id),
            ));
        }
        tally.add(&episode.split, 1, episode.steps.len() as u64, 0);
        problems.extend(check_frame_sizes(root, &manifest, episode, at));
    });
    check_records::<QaRecord>(root, &rules, QA_FILE, &mut problems, |qa, at, problems| {
        if !ids.insert(qa.qa_id.clone()) {
            problems.push(DatasetError::invalid(
                root.join(QA_FILE),
                at,
                format!("duplicate qa_id {:?}", qa.qa_id),
            ));
        }
        tally.add(&qa.split, 0, 0, 1);
    });
    problems.extend(check_counts(root, &manifest, &tally));
    problems
}

fn check_occupancy(root: &Path, manifest: &Manifest) -> Vec<DatasetError> {
    let store = match OccupancyStore::open(root, manifest) {
        Ok(store) => store,
        Err(problems) => return problems,
    };
    let mut problems = Vec::new();
    let mut bad = HashSet::new();
    store.check_entries(&mut |e| {
        if let Location::Sample(sample) = e.location() {
            bad.insert(sample);
        }
        problems.push(e);
        true
    });
    let unreadable: Vec<DatasetError> = (0..store.count())
        .into_par_iter()
        .filter(|sample| !bad.contains(sample))
        .filter_map(|sample| store.read(sample).err())
        .collect();
    problems.extend(unreadable);
    problems
}

/// Streams one records file; `inspect` sees each record that parsed, valid or not, with its line.
fn check_records<T: Record>(
    root: &Path,
    rules: &RecordRules,
    name: &str,
    problems: &mut Vec<DatasetError>,
    mut inspect: impl FnMut(&T, Location, &mut Vec<DatasetError>),
) {
    let mut reader = match RecordReader::<T>::open(&root.join(name), rules.clone()) {
        Ok(reader) => reader,
        Err(e) => return problems.push(e),
    };
    while let Some(record) = reader.next_with_problems() {
        match record {
            Ok((record, record_problems)) => {
                if !record_problems.is_empty() {
                    problems.push(reader.error(record_problems.join("; ")));
                }
                inspect(&record, Location::Line(reader.line()), problems);
            }
            Err(e) => problems.push(e),
        }
    }
}

/// Each step's frame `i`, where it exists, must decode as an image of camera `i`'s size, and
/// its depth image `i` must be a 16-bit grey PNG of that size.
fn check_frame_sizes(
    root: &Path,
    manifest: &Manifest,
    episode: &EpisodeRecord,
    at: Location,
) -> Vec<DatasetError> {
    // (step, camera, path, is depth)
    let files: Vec<(usize, usize, &String, bool)> = episode
        .steps
        .iter()
        .enumerate()
        .flat_map(|(s, step)| {
            let frames = step.frames.iter().enumerate().map(move |(c, f)| (s, c, f, false));
            frames.chain(step.depth.iter().enumerate().map(move |(c, d)| (s, c, d, true)))
        })
        .collect();
    files
        .par_iter()
        .filter_map(|&(step, camera, file, is_depth)| {
            let spec = manifest.cameras.get(camera)?;
            let path = root.join(file);
            if !is_relative_inside(file) || !path.is_file() {
                return None; // reported by the record's own checks
            }
            let (kind, message) = if is_depth {
                ("depth", check_header(&path, spec).err()?)
            } else {
                let message = match image::image_dimensions(&path) {
                    Ok(size) if size == (spec.width, spec.height) => return None,
                    Ok(size) => {
                        format!("is {size:?}; camera {:?} is {}x{}", spec.name, spec.width, spec.height)
                    }
                    Err(e) => format!("cannot be read as an image: {e}"),
                };
                ("frame", message)
            };
            let what = format!("episode {} step {step}: {kind} {file:?} {message}", episode.episode_id);
            Some(DatasetError::invalid(root.join(EPISODES_FILE), at, what))
        })
        .collect()
}

/// Records counted while streaming, overall and per split.
#[derive(Default)]
struct Tally {
    counts: Counts,
    splits: BTreeMap<String, SplitCounts>,
}

impl Tally {
    fn add(&mut self, split: &str, episodes: u64, steps: u64, qa: u64) {
        self.counts.episodes += episodes;
        self.counts.steps += steps;
        self.counts.qa += qa;
        let s = self.splits.entry(split.to_owned()).or_default();
        s.episodes += episodes;
        s.steps += steps;
        s.qa += qa;
    }
}

fn count_files(dir: &Path) -> std::io::Result<u64> {
    let mut n = 0;
    for entry in std::fs::read_dir(dir)? {
        let entry = entry?;
        n += if entry.file_type()?.is_dir() { count_files(&entry.path())? } else { 1 };
    }
    Ok(n)
}

/// Files under `root/dir`, recursively; 0 when `dir` may be absent and is.
fn files_under(root: &Path, dir: &str, may_be_absent: bool) -> Result<u64, DatasetError> {
    let dir = root.join(dir);
    if may_be_absent && !dir.exists() {
        return Ok(0);
    }
    count_files(&dir).map_err(|e| DatasetError::io(dir, e))
}

fn check_counts(root: &Path, manifest: &Manifest, tally: &Tally) -> Vec<DatasetError> {
    let path = root.join(MANIFEST_FILE);
    let mut problems = Vec::new();
    let (m, t) = (&manifest.counts, &tally.counts);
    let counted = [
        ("episodes", m.episodes, Ok(t.episodes)),
        ("steps", m.steps, Ok(t.steps)),
        ("qa", m.qa, Ok(t.qa)),
        ("frames", m.frames, files_under(root, FRAMES_DIR, false)),
        // A dataset without depth (every version-1 one) has no `depth/` directory.
        ("depth", m.depth, files_under(root, DEPTH_DIR, true)),
    ];
    for (what, expected, found) in counted {
        match found {
            Ok(found) if found != expected => problems.push(DatasetError::invalid(
                &path,
                Location::File,
                format!("counts {what} is {expected}, but {found} were found"),
            )),
            Ok(_) => {}
            Err(e) => problems.push(e),
        }
    }
    for (name, expected) in &manifest.splits {
        let found = tally.splits.get(name).copied().unwrap_or_default();
        if *expected != found {
            problems.push(DatasetError::invalid(
                &path,
                Location::File,
                format!("split {name:?} is {expected:?} in the manifest, but {found:?} was found"),
            ));
        }
    }
    problems
}
