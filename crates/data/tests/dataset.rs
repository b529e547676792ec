//! Dataset format v2 (and reading v1): writer → reader round trips, depth included, and one clear
//! error for each kind of bad input.

use std::fs;
use std::path::{Path, PathBuf};

use data::dataset::{
    Dataset, DatasetSpec, DatasetWriter, EpisodeRecord, Generator, QaKind, QaRecord, StepRecord, TaskKind,
    validate,
};
use data::{AxisSpec, CameraMount, CameraSpec, GridSpec, OccupancyGrid, Pose2, Trajectory, Voxel, Waypoint};
use image::{Rgb, RgbImage};
use proptest::prelude::*;

const WAYPOINTS: usize = 3;

fn grid() -> GridSpec {
    GridSpec {
        x: AxisSpec::new(-0.4, 0.8, 0.1),
        y: AxisSpec::new(-0.3, 0.3, 0.1),
        z: AxisSpec::new(0.0, 0.5, 0.1),
    }
}

fn cameras() -> Vec<CameraSpec> {
    vec![
        CameraSpec::from_hfov("front", 8, 6, 1.5, CameraMount { z: 0.4, ..Default::default() }),
        CameraSpec::from_hfov("left", 4, 4, 1.5, CameraMount { z: 0.4, yaw: 1.57, ..Default::default() }),
    ]
}

fn spec(samples_per_shard: u64) -> DatasetSpec {
    DatasetSpec {
        generator: Generator { name: "dataset-test".into(), seed: 7 },
        grid: grid(),
        cameras: cameras(),
        trajectory_waypoints: WAYPOINTS,
        splits: vec!["train".into(), "test".into()],
        samples_per_shard,
    }
}

/// A grid with a deterministic pattern that differs per `seed`.
fn pattern(seed: u64) -> OccupancyGrid {
    let spec = grid();
    let mut g = OccupancyGrid::new(spec);
    for i in 0..spec.voxel_count() {
        if (i as u64 * 2_654_435_761 + seed * 97).is_multiple_of(5) {
            g.set(spec.voxel_at(i), true);
        }
    }
    g
}

fn frame(camera: &CameraSpec, shade: u8) -> RgbImage {
    RgbImage::from_pixel(camera.width, camera.height, Rgb([shade, 255 - shade, 17]))
}

/// A depth map of `camera` that differs per `seed`: metres along the optical axis, with some
/// pixels that see nothing (`INFINITY`).
fn depth_map(camera: &CameraSpec, seed: usize) -> Vec<f32> {
    (0..(camera.width * camera.height) as usize)
        .map(|i| {
            if (i + seed).is_multiple_of(5) {
                f32::INFINITY
            } else {
                0.2 + ((i * 37 + seed * 11) % 997) as f32 * 0.012_34
            }
        })
        .collect()
}

/// The fixture's steps with depth: all but every third.
fn has_depth(step: usize) -> bool {
    step % 3 != 2
}

/// Depth read back is the depth written to within half a millimetre (plus f32 rounding), and
/// `INFINITY` stays `INFINITY`.
fn assert_depth_close(read: &[f32], written: &[f32]) {
    assert_eq!(read.len(), written.len());
    for (i, (&r, &w)) in read.iter().zip(written).enumerate() {
        if w.is_infinite() {
            assert_eq!(r, f32::INFINITY, "pixel {i}");
        } else {
            assert!((r - w).abs() <= 0.5e-3 + 1e-5, "pixel {i}: read {r} m, wrote {w} m");
        }
    }
}

/// Writes `episodes` episodes of `steps` steps each (every other step with occupancy, depth on
/// the steps [`has_depth`] picks) and one QA sample per episode; returns the episodes and QA as
/// written.
fn write(dir: &Path, episodes: usize, steps: usize, shard: u64) -> (Vec<EpisodeRecord>, Vec<QaRecord>) {
    write_named(dir, "", episodes, steps, shard)
}

/// [`write`] with every episode and QA id starting with `prefix`.
fn write_named(
    dir: &Path,
    prefix: &str,
    episodes: usize,
    steps: usize,
    shard: u64,
) -> (Vec<EpisodeRecord>, Vec<QaRecord>) {
    let mut writer = DatasetWriter::create(dir, spec(shard)).unwrap();
    let (mut written, mut qas) = (Vec::new(), Vec::new());
    for e in 0..episodes {
        let id = format!("{prefix}ep-{e:03}");
        let mut records = Vec::new();
        for s in 0..steps {
            let frames = cameras()
                .iter()
                .enumerate()
                .map(|(c, cam)| writer.write_frame(&id, s, c, &frame(cam, (e * 10 + s) as u8)).unwrap())
                .collect();
            let depth = if has_depth(s) {
                let seed = e * 10 + s;
                let cams = cameras();
                (0..cams.len())
                    .map(|c| writer.write_depth(&id, s, c, &depth_map(&cams[c], seed)).unwrap())
                    .collect()
            } else {
                vec![]
            };
            let occupancy = if s % 2 == 0 {
                Some(writer.add_occupancy(&pattern((e * steps + s) as u64)).unwrap())
            } else {
                None
            };
            let trajectory = Trajectory {
                waypoints: (1..=WAYPOINTS)
                    .map(|m| Waypoint { x: 0.25 * m as f64, y: 0.01 * s as f64, theta: 0.1 })
                    .collect(),
            };
            records.push(StepRecord {
                time: s as f64 * 0.5,
                pose: Pose2::new(s as f64 * 0.25, e as f64, 0.2),
                frames,
                depth,
                trajectory,
                occupancy,
                pedestrians: if s % 3 == 1 { vec![[1.0, 2.0, 0.25]] } else { vec![] },
            });
        }
        let episode = EpisodeRecord {
            episode_id: id.clone(),
            scene_id: format!("scene-{}", e % 2),
            split: if e % 3 == 2 { "test".into() } else { "train".into() },
            task: [TaskKind::PointGoal, TaskKind::Vln, TaskKind::Urban][e % 3],
            instruction: format!("walk {e} metres forward and stop by the door"),
            // Point-goal and urban episodes need a goal; VLN ones have one on even `e` only.
            goal: (e % 3 != 1 || e % 2 == 0).then_some([e as f64, 1.0]),
            steps: records,
        };
        writer.add_episode(&episode).unwrap();
        let qa = QaRecord {
            qa_id: format!("{prefix}qa-{e:03}"),
            scene_id: episode.scene_id.clone(),
            split: episode.split.clone(),
            kind: if e % 2 == 0 { QaKind::Image } else { QaKind::Video },
            question: "Which way did you turn?".into(),
            answer: "left".into(),
            frames: episode.steps.iter().map(|s| s.frames[0].clone()).collect(),
        };
        writer.add_qa(&qa).unwrap();
        written.push(episode);
        qas.push(qa);
    }
    writer.finish().unwrap();
    (written, qas)
}

fn read_back(dir: &Path) -> (Dataset, Vec<EpisodeRecord>, Vec<QaRecord>) {
    let dataset = Dataset::open(dir).unwrap();
    let episodes = dataset.episodes().unwrap().collect::<Result<Vec<_>, _>>().unwrap();
    let qa = dataset.qa().unwrap().collect::<Result<Vec<_>, _>>().unwrap();
    (dataset, episodes, qa)
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(12))]
    #[test]
    fn writer_reader_round_trip(episodes in 1usize..5, steps in 1usize..5, shard in 1u64..4) {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join("ds");
        let (written, written_qa) = write(&dir, episodes, steps, shard);
        let (dataset, episodes_read, qa_read) = read_back(&dir);
        prop_assert_eq!(&episodes_read, &written);
        prop_assert_eq!(&qa_read, &written_qa);
        let m = dataset.manifest();
        prop_assert_eq!(m.counts.episodes, episodes as u64);
        prop_assert_eq!(m.counts.steps, (episodes * steps) as u64);
        prop_assert_eq!(m.version, 2);
        prop_assert_eq!(m.counts.frames, (episodes * steps * 2) as u64);
        prop_assert_eq!(m.counts.depth, (episodes * (0..steps).filter(|&s| has_depth(s)).count() * 2) as u64);
        prop_assert_eq!(m.counts.occupancy_samples, (episodes * steps.div_ceil(2)) as u64);
        prop_assert_eq!(m.occupancy.shards.len() as u64, m.counts.occupancy_samples.div_ceil(shard));
        // Every occupancy label comes back bit for bit, one at a time and as a parallel batch.
        let mut samples = Vec::new();
        for (e, episode) in written.iter().enumerate() {
            for (s, step) in episode.steps.iter().enumerate() {
                if let Some(sample) = step.occupancy {
                    prop_assert_eq!(dataset.occupancy(sample).unwrap(), pattern((e * steps + s) as u64));
                    samples.push(sample);
                }
                for (c, f) in step.frames.iter().enumerate() {
                    prop_assert_eq!(dataset.load_frame(f, c).unwrap(), frame(&cameras()[c], (e * 10 + s) as u8));
                }
                let depth = dataset.read_step_depth(step).unwrap();
                prop_assert_eq!(depth.len(), if has_depth(s) { 2 } else { 0 });
                for (c, d) in depth.iter().enumerate() {
                    assert_depth_close(d, &depth_map(&cameras()[c], e * 10 + s));
                }
            }
        }
        samples.reverse();
        let batch = dataset.occupancy_batch(&samples).unwrap();
        let mut dense = vec![0.0; samples.len() * grid().voxel_count()];
        dataset.occupancy_dense_batch(&samples, &mut dense).unwrap();
        for (i, (&sample, grid)) in samples.iter().zip(&batch).enumerate() {
            prop_assert_eq!(grid, &dataset.occupancy(sample).unwrap());
            let n = grid.spec().voxel_count();
            prop_assert_eq!(&dense[i * n..(i + 1) * n], &grid.to_dense()[..]);
        }
        prop_assert!(validate(&dir).is_empty(), "{:?}", validate(&dir));
    }
}

#[test]
fn same_input_gives_same_bytes() {
    let tmp = tempfile::tempdir().unwrap();
    let (a, b) = (tmp.path().join("a"), tmp.path().join("b"));
    write(&a, 3, 3, 2);
    write(&b, 3, 3, 2);
    for name in [
        "manifest.json",
        "episodes.jsonl",
        "qa.jsonl",
        "occupancy/index.bin",
        "occupancy/shard-00000.bin",
        "depth/ep-001/00001_left.png",
    ] {
        assert_eq!(fs::read(a.join(name)).unwrap(), fs::read(b.join(name)).unwrap(), "{name}");
    }
}

/// A writer killed before it finished leaves its staging directory; the next writer of the same
/// dataset removes it (its process is gone) and keeps a live process's.
#[test]
fn a_killed_writers_staging_directory_is_removed_by_the_next_writer() {
    let tmp = tempfile::tempdir().unwrap();
    // No process has a pid above the kernel's limit (at most 2^22).
    let dead = tmp.path().join(".d.partial-4999999");
    // Process 1 (init) lives as long as the machine.
    let live = tmp.path().join(".d.partial-1");
    let other = tmp.path().join(".e.partial-4999999");
    for dir in [&dead, &live, &other] {
        fs::create_dir_all(dir.join("frames")).unwrap();
    }
    write(&tmp.path().join("d"), 1, 2, 2);
    assert!(!dead.exists(), "the dead writer's staging is gone");
    assert!(other.exists(), "another dataset's staging is not touched");
    assert!(live.exists(), "a live process's staging is kept");
    let names: Vec<_> = fs::read_dir(tmp.path()).unwrap().map(|e| e.unwrap().file_name()).collect();
    assert_eq!(names.len(), 3, "{names:?}");
}

/// A valid dataset in a fresh temporary directory, for corrupting.
fn fixture() -> (tempfile::TempDir, PathBuf) {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("ds");
    write(&dir, 3, 4, 3);
    (tmp, dir)
}

fn open_error(dir: &Path) -> String {
    Dataset::open(dir).unwrap_err().to_string()
}

/// The first error met while reading every episode record.
fn episode_error(dir: &Path) -> String {
    let dataset = Dataset::open(dir).unwrap();
    dataset.episodes().unwrap().find_map(Result::err).expect("a bad episode").to_string()
}

fn assert_contains(text: &str, parts: &[&str]) {
    for part in parts {
        assert!(text.contains(part), "{text:?} should contain {part:?}");
    }
}

fn rewrite(path: &Path, edit: impl FnOnce(String) -> String) {
    let text = fs::read_to_string(path).unwrap();
    fs::write(path, edit(text)).unwrap();
}

#[test]
fn truncated_shard() {
    let (_tmp, dir) = fixture();
    let shard = dir.join("occupancy/shard-00001.bin");
    let len = fs::metadata(&shard).unwrap().len();
    fs::OpenOptions::new().write(true).open(&shard).unwrap().set_len(len - 5).unwrap();
    // Shard 1 holds samples 3, 4, 5: the last one is cut.
    assert_contains(
        &open_error(&dir),
        &["occupancy/index.bin", "occupancy sample 5", "shard-00001.bin", "truncated"],
    );
    let problems = validate(&dir);
    assert_eq!(problems.len(), 1, "{problems:?}");
}

#[test]
fn index_entry_past_the_end_of_a_shard() {
    let (_tmp, dir) = fixture();
    let index = dir.join("occupancy/index.bin");
    let mut bytes = fs::read(&index).unwrap();
    let entry = 24 + 2 * 16; // sample 2
    bytes[entry + 8..entry + 16].copy_from_slice(&1_000_000u64.to_le_bytes());
    fs::write(&index, bytes).unwrap();
    assert_contains(&open_error(&dir), &["occupancy/index.bin", "occupancy sample 2", "outside shard"]);
}

#[test]
fn corrupt_sample_fails_its_checksum() {
    let (_tmp, dir) = fixture();
    let shard = dir.join("occupancy/shard-00000.bin");
    let mut bytes = fs::read(&shard).unwrap();
    bytes[24 + 3] ^= 0xff; // sample 0
    fs::write(&shard, bytes).unwrap();
    let dataset = Dataset::open(&dir).unwrap();
    let err = dataset.occupancy(0).unwrap_err().to_string();
    assert_contains(&err, &["shard-00000.bin", "occupancy sample 0", "CRC-32"]);
    assert!(dataset.occupancy(1).is_ok());
    assert_eq!(validate(&dir).len(), 1);
}

#[test]
fn malformed_json_line() {
    let (_tmp, dir) = fixture();
    rewrite(&dir.join("episodes.jsonl"), |t| {
        let mut lines: Vec<&str> = t.lines().collect();
        lines[1] = "{\"episode_id\": \"ep-001\", \"steps\": [";
        lines.join("\n") + "\n"
    });
    assert_contains(&episode_error(&dir), &["episodes.jsonl", "line 2", "malformed record"]);
    // The reader goes on after a bad line.
    let dataset = Dataset::open(&dir).unwrap();
    let results: Vec<_> = dataset.episodes().unwrap().collect();
    assert_eq!(results.len(), 3);
    assert!(results[0].is_ok() && results[1].is_err() && results[2].is_ok());
}

#[test]
fn missing_frame_file() {
    let (_tmp, dir) = fixture();
    fs::remove_file(dir.join("frames/ep-001/00002_left.png")).unwrap();
    assert_contains(
        &episode_error(&dir),
        &["episodes.jsonl", "line 2", "episode ep-001 step 2", "frames/ep-001/00002_left.png", "missing"],
    );
    let problems: Vec<String> = validate(&dir).iter().map(ToString::to_string).collect();
    // The episode line and the frame count both report it.
    assert_eq!(problems.len(), 2, "{problems:?}");
    assert!(problems.iter().any(|p| p.contains("counts frames is 24, but 23 were found")));
}

#[test]
fn grid_size_not_matching_the_manifest() {
    let (_tmp, dir) = fixture();
    rewrite(&dir.join("manifest.json"), |t| t.replacen("\"max\": 0.8", "\"max\": 0.9", 1));
    assert_contains(
        &open_error(&dir),
        &["shard-00000.bin", "[5, 12, 6]", "does not match the manifest's [5, 13, 6]"],
    );
    // Every shard is reported, not just the first.
    assert_eq!(validate(&dir).len(), 2);
    // The writer refuses grids of another spec.
    let tmp = tempfile::tempdir().unwrap();
    let mut writer = DatasetWriter::create(&tmp.path().join("w"), spec(4)).unwrap();
    let err = writer.add_occupancy(&OccupancyGrid::new(GridSpec::default())).unwrap_err().to_string();
    assert_contains(&err, &["occupancy sample 0", "does not match"]);
}

#[test]
fn nan_in_a_trajectory() {
    // JSON has no NaN: the writer refuses it before anything is written ...
    let tmp = tempfile::tempdir().unwrap();
    let mut writer = DatasetWriter::create(&tmp.path().join("w"), spec(4)).unwrap();
    let frames =
        (0..2).map(|c| writer.write_frame("ep-0", 0, c, &frame(&cameras()[c], 0)).unwrap()).collect();
    let mut trajectory = Trajectory { waypoints: vec![Waypoint::default(); WAYPOINTS] };
    trajectory.waypoints[1].y = f64::NAN;
    let step = StepRecord {
        time: 0.0,
        pose: Pose2::default(),
        frames,
        depth: vec![],
        trajectory,
        occupancy: None,
        pedestrians: vec![],
    };
    let episode = EpisodeRecord {
        episode_id: "ep-0".into(),
        scene_id: "s".into(),
        split: "train".into(),
        task: TaskKind::PointGoal,
        instruction: "go".into(),
        goal: Some([1.0, 0.0]),
        steps: vec![step],
    };
    let err = writer.add_episode(&episode).unwrap_err().to_string();
    assert_contains(&err, &["episodes.jsonl", "line 1", "episode ep-0 step 0", "waypoint 1 is not finite"]);
    // ... and a file whose trajectory holds `null` (what NaN becomes elsewhere) is a line error.
    let (_tmp, dir) = fixture();
    rewrite(&dir.join("episodes.jsonl"), |t| {
        t.replacen("\"trajectory\":[[0.25,", "\"trajectory\":[[null,", 1)
    });
    assert_contains(&episode_error(&dir), &["episodes.jsonl", "line 1", "malformed record", "null"]);
}

#[test]
fn goal_conditioned_episode_without_goal() {
    let (_tmp, dir) = fixture();
    rewrite(&dir.join("episodes.jsonl"), |t| {
        let first = t.lines().next().unwrap();
        assert!(first.contains("\"task\":\"pointgoal\"") && first.contains("\"goal\":[0.0,1.0],"), "{first}");
        t.replacen("\"goal\":[0.0,1.0],", "", 1)
    });
    assert_contains(
        &episode_error(&dir),
        &["episodes.jsonl", "line 1", "episode ep-000", "task \"pointgoal\" needs a `goal`"],
    );
}

#[test]
fn unknown_format_version() {
    let (_tmp, dir) = fixture();
    rewrite(&dir.join("manifest.json"), |t| t.replacen("\"version\": 2", "\"version\": 3", 1));
    assert_contains(
        &open_error(&dir),
        &["manifest.json", "unknown format version Some(3)", "reads versions 1 and 2"],
    );
    assert_eq!(validate(&dir).len(), 1);
}

#[test]
fn unknown_manifest_field() {
    let (_tmp, dir) = fixture();
    rewrite(&dir.join("manifest.json"), |t| t.replacen("\"generator\"", "\"colour\": 1, \"generator\"", 1));
    assert_contains(&open_error(&dir), &["manifest.json", "unknown field `colour`"]);
}

#[test]
fn counts_not_matching_the_manifest() {
    let (_tmp, dir) = fixture();
    rewrite(&dir.join("manifest.json"), |t| {
        t.replacen("\"occupancy_samples\": 6", "\"occupancy_samples\": 7", 1)
    });
    assert_contains(&open_error(&dir), &["index.bin", "holds 6 samples; the manifest says 7"]);
    let (_tmp, dir) = fixture();
    rewrite(&dir.join("qa.jsonl"), |t| t.lines().take(2).collect::<Vec<_>>().join("\n") + "\n");
    let problems: Vec<String> = validate(&dir).iter().map(ToString::to_string).collect();
    assert!(problems.iter().any(|p| p.contains("counts qa is 3, but 2 were found")), "{problems:?}");
    assert!(problems.iter().any(|p| p.contains("split \"test\"")), "{problems:?}");
}

#[test]
fn validate_reports_every_problem() {
    let (_tmp, dir) = fixture();
    fs::remove_file(dir.join("frames/ep-000/00000_front.png")).unwrap();
    rewrite(&dir.join("episodes.jsonl"), |t| {
        let mut lines: Vec<String> = t.lines().map(str::to_owned).collect();
        lines[2] = lines[2].replace("\"split\":\"test\"", "\"split\":\"holdout\"");
        lines.join("\n") + "\n"
    });
    let shard = dir.join("occupancy/shard-00001.bin");
    let mut bytes = fs::read(&shard).unwrap();
    bytes[24] ^= 1;
    fs::write(&shard, bytes).unwrap();
    // A wrong-size frame is caught by the validator's image check.
    image::RgbImage::new(3, 3).save(dir.join("frames/ep-001/00000_front.png")).unwrap();
    let problems: Vec<String> = validate(&dir).iter().map(ToString::to_string).collect();
    let expect =
        ["00000_front.png\" is missing", "\"holdout\" is not one of", "CRC-32", "is (3, 3)", "counts frames"];
    for e in expect {
        assert!(problems.iter().any(|p| p.contains(e)), "{e:?} not in {problems:#?}");
    }
}

#[test]
fn interrupted_write_leaves_no_dataset() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("ds");
    {
        let mut writer = DatasetWriter::create(&dir, spec(2)).unwrap();
        writer.add_occupancy(&pattern(1)).unwrap();
        writer.write_frame("ep-0", 0, 0, &frame(&cameras()[0], 1)).unwrap();
        assert!(!dir.exists(), "nothing appears at the target before finish");
        assert!(Dataset::open(&dir).is_err());
        // Dropped without finish: the write was interrupted.
    }
    assert!(!dir.exists());
    assert_eq!(fs::read_dir(tmp.path()).unwrap().count(), 0, "the staging directory is removed");
    // An existing target is never overwritten.
    write(&dir, 1, 1, 1);
    let err = DatasetWriter::create(&dir, spec(2)).err().unwrap().to_string();
    assert_contains(&err, &["already exists"]);
}

#[test]
fn writer_rejects_records_that_reference_what_was_not_written() {
    let tmp = tempfile::tempdir().unwrap();
    let mut writer = DatasetWriter::create(&tmp.path().join("w"), spec(4)).unwrap();
    let step = StepRecord {
        time: 0.0,
        pose: Pose2::default(),
        frames: vec!["frames/x/00000_front.png".into()],
        depth: vec!["depth/x/00000_front.png".into()],
        trajectory: Trajectory { waypoints: vec![Waypoint::default(); 2] },
        occupancy: Some(0),
        pedestrians: vec![],
    };
    let episode = EpisodeRecord {
        episode_id: "ep/../x".into(),
        scene_id: "s".into(),
        split: "val".into(),
        task: TaskKind::Vln,
        instruction: "go".into(),
        goal: None,
        steps: vec![step],
    };
    let err = writer.add_episode(&episode).unwrap_err().to_string();
    for part in [
        "`episode_id` \"ep/../x\"",
        "split \"val\"",
        "1 frames, expected one per camera (2)",
        "is missing",
        "1 depth images, expected none or one per camera (2)",
        "depth file \"depth/x/00000_front.png\" is missing",
        "2 waypoints, expected 3",
        "occupancy sample 0 out of range",
    ] {
        assert!(err.contains(part), "{part:?} not in {err}");
    }
    let wrong_size = RgbImage::new(3, 3);
    assert!(writer.write_frame("ep-0", 0, 0, &wrong_size).unwrap_err().to_string().contains("8x6"));
    assert!(writer.write_frame("../up", 0, 0, &frame(&cameras()[0], 0)).is_err());
    assert!(writer.write_frame("ep-0", 0, 5, &frame(&cameras()[0], 0)).is_err());
}

#[test]
fn occupancy_reads_check_the_request() {
    let (_tmp, dir) = fixture();
    let dataset = Dataset::open(&dir).unwrap();
    assert_contains(
        &dataset.occupancy(6).unwrap_err().to_string(),
        &["occupancy sample 6", "no such sample"],
    );
    let mut small = vec![0.0; 10];
    assert!(dataset.occupancy_dense_batch(&[0], &mut small).is_err());
    assert!(dataset.load_frame("../../etc/passwd", 0).is_err());
    let g = dataset.occupancy(0).unwrap();
    assert_eq!(g.get(Voxel { x: 0, y: 0, z: 0 }), pattern(0).get(Voxel { x: 0, y: 0, z: 0 }));
}

#[test]
fn validate_command_exits_non_zero_and_lists_problems() {
    let (_tmp, dir) = fixture();
    let bin = env!("CARGO_BIN_EXE_data");
    let ok = std::process::Command::new(bin).arg("validate").arg(&dir).output().unwrap();
    assert!(ok.status.success());
    fs::remove_file(dir.join("frames/ep-002/00001_front.png")).unwrap();
    fs::remove_file(dir.join("frames/ep-002/00003_left.png")).unwrap();
    let bad = std::process::Command::new(bin).arg("validate").arg(&dir).output().unwrap();
    assert_eq!(bad.status.code(), Some(1));
    let stderr = String::from_utf8(bad.stderr).unwrap();
    // One line for the episode (both frames), one for the QA sample that shares a frame, one count.
    assert_contains(&stderr, &["line 3", "00001_front.png", "00003_left.png", "qa qa-002", "3 problem(s)"]);
}

#[test]
fn append_aggregates_datasets_with_their_frames_and_occupancy() {
    let tmp = tempfile::tempdir().unwrap();
    let (a, b, both) = (tmp.path().join("a"), tmp.path().join("b"), tmp.path().join("both"));
    let (episodes_a, qa_a) = write_named(&a, "", 3, 3, 2);
    let (episodes_b, qa_b) = write_named(&b, "more-", 2, 2, 1);
    let mut writer = DatasetWriter::create(&both, spec(4)).unwrap();
    writer.append(&Dataset::open(&a).unwrap()).unwrap();
    writer.append(&Dataset::open(&b).unwrap()).unwrap();
    writer.finish().unwrap();

    let (dataset, episodes, qa) = read_back(&both);
    let sources = [(Dataset::open(&a).unwrap(), &episodes_a), (Dataset::open(&b).unwrap(), &episodes_b)];
    let originals: Vec<_> = sources.iter().flat_map(|(d, es)| es.iter().map(move |e| (d, e))).collect();
    assert_eq!(episodes.len(), originals.len());
    for (merged, (source, original)) in episodes.iter().zip(originals) {
        assert_eq!((&merged.episode_id, &merged.instruction), (&original.episode_id, &original.instruction));
        for (m, o) in merged.steps.iter().zip(&original.steps) {
            assert_eq!((m.pose, &m.trajectory, &m.frames), (o.pose, &o.trajectory, &o.frames));
            for (c, f) in m.frames.iter().enumerate() {
                assert_eq!(dataset.load_frame(f, c).unwrap(), source.load_frame(f, c).unwrap());
            }
            assert_eq!(m.depth, o.depth);
            assert_eq!(dataset.read_step_depth(m).unwrap(), source.read_step_depth(o).unwrap());
            match (m.occupancy, o.occupancy) {
                (Some(x), Some(y)) => assert_eq!(dataset.occupancy(x).unwrap(), source.occupancy(y).unwrap()),
                (x, y) => assert_eq!((x, y), (None, None)),
            }
        }
    }
    assert_eq!(qa, [qa_a, qa_b].concat());
    let c = dataset.manifest().counts;
    // The QA frames are the steps' frames: copied once, counted once.
    assert_eq!((c.episodes, c.frames, c.qa), (5, 3 * 3 * 2 + 2 * 2 * 2, 5));
    assert_eq!(c.occupancy_samples, 3 * 2 + 2);
    // Depth on steps 0 and 1 of each episode, two cameras.
    assert_eq!(c.depth, (3 * 2 + 2 * 2) * 2);
    assert!(validate(&both).is_empty());
}

#[test]
fn append_refuses_other_grids_and_repeated_ids() {
    let tmp = tempfile::tempdir().unwrap();
    let a = tmp.path().join("a");
    write(&a, 2, 2, 1);
    let source = Dataset::open(&a).unwrap();

    let mut other = spec(1);
    other.grid.x = AxisSpec::new(-0.4, 1.2, 0.1);
    let mut writer = DatasetWriter::create(&tmp.path().join("x"), other).unwrap();
    let e = writer.append(&source).unwrap_err().to_string();
    assert_contains(&e, &["manifest.json", "grid differs"]);

    let mut writer = DatasetWriter::create(&tmp.path().join("y"), spec(1)).unwrap();
    writer.append(&source).unwrap();
    let e = writer.append(&source).unwrap_err().to_string();
    assert_contains(&e, &["episodes.jsonl", "line 3", "\"ep-000\" was already written"]);
    drop(writer);
    assert!(!tmp.path().join("y").exists());
}

/// A one-episode, one-step dataset whose step has `depth` on camera 1 ("left", 4 × 4) and the
/// fixture's pattern on camera 0; returns the open dataset and the step as read.
fn one_step_with_depth(dir: &Path, left: &[f32]) -> (Dataset, StepRecord) {
    let mut writer = DatasetWriter::create(dir, spec(4)).unwrap();
    let cams = cameras();
    let frames = (0..2).map(|c| writer.write_frame("ep-0", 0, c, &frame(&cams[c], 0)).unwrap()).collect();
    let depth = vec![
        writer.write_depth("ep-0", 0, 0, &depth_map(&cams[0], 3)).unwrap(),
        writer.write_depth("ep-0", 0, 1, left).unwrap(),
    ];
    assert_eq!(depth, ["depth/ep-0/00000_front.png", "depth/ep-0/00000_left.png"]);
    let step = StepRecord {
        time: 0.0,
        pose: Pose2::default(),
        frames,
        depth,
        trajectory: Trajectory { waypoints: vec![Waypoint::default(); WAYPOINTS] },
        occupancy: None,
        pedestrians: vec![],
    };
    let episode = EpisodeRecord {
        episode_id: "ep-0".into(),
        scene_id: "s".into(),
        split: "train".into(),
        task: TaskKind::Vln,
        instruction: "go".into(),
        goal: None,
        steps: vec![step],
    };
    writer.add_episode(&episode).unwrap();
    let manifest = writer.finish().unwrap();
    assert_eq!((manifest.version, manifest.counts.depth), (2, 2));
    let dataset = Dataset::open(dir).unwrap();
    let step = dataset.episodes().unwrap().next().unwrap().unwrap().steps.remove(0);
    (dataset, step)
}

#[test]
fn depth_round_trips_in_millimetres() {
    let tmp = tempfile::tempdir().unwrap();
    #[rustfmt::skip]
    let left = [
        0.012_345, 1.2344, 1.2346, 39.999_9,
        f32::INFINITY, 0.5, 7.0, 12.3456,
        65.0, 65.534, 65.535, 65.6,
        70.0, 1.0e9, f32::MAX, 0.0,
    ];
    let (dataset, step) = one_step_with_depth(&tmp.path().join("ds"), &left);
    let read = dataset.read_step_depth(&step).unwrap();
    assert_depth_close(&read[0], &depth_map(&cameras()[0], 3));
    // Within half a millimetre up to 65.534 m; no surface stays no surface.
    assert_depth_close(&read[1][..11], &left[..11]);
    assert_eq!(read[1][4], f32::INFINITY);
    // Finite depths past 65.534 m saturate at 65.535 m; a surface at 0 m reads as 1 mm, not "none".
    assert_eq!(&read[1][11..], &[65.535, 65.535, 65.535, 65.535, 0.001]);
    assert_eq!(dataset.read_depth(&step.depth[1], 1).unwrap(), read[1]);
    // On disk: 16-bit grey, millimetres, 0 for no surface.
    let png = image::open(tmp.path().join("ds").join(&step.depth[1])).unwrap();
    assert_eq!(png.color(), image::ColorType::L16);
    let mm = png.into_luma16().into_raw();
    assert_eq!(&mm[..5], &[12, 1234, 1235, 40000, 0]);
    assert_eq!(&mm[11..], &[65535, 65535, 65535, 65535, 1]);
    assert!(validate(&tmp.path().join("ds")).is_empty());
}

#[test]
fn writer_refuses_bad_depth() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("w");
    let writer = DatasetWriter::create(&dir, spec(4)).unwrap();
    let front = &cameras()[0];
    let mut depth = depth_map(front, 0);
    for (bad, what) in [(f32::NAN, "NaN"), (-0.25, "-0.25"), (f32::NEG_INFINITY, "-inf")] {
        depth[8 + 2] = bad; // column 2 of row 1 (the camera is 8 wide)
        let err = writer.write_depth("ep-0", 3, 0, &depth).unwrap_err().to_string();
        assert_contains(&err, &["depth/ep-0/00003_front.png", "pixel (col 2, row 1)", what, "metres ≥ 0"]);
    }
    let err = writer.write_depth("ep-0", 0, 0, &[1.0; 47]).unwrap_err().to_string();
    assert_contains(&err, &["depth/ep-0/00000_front.png", "47 depth values", "\"front\" is 8x6 = 48 pixels"]);
    let err = writer.write_depth("ep-0", 0, 2, &[1.0; 48]).unwrap_err().to_string();
    assert_contains(&err, &["camera 2 does not exist (2 cameras)"]);
    let err = writer.write_depth("../up", 0, 0, &[1.0; 48]).unwrap_err().to_string();
    assert_contains(&err, &["depth key \"../up\""]);
    // Nothing refused was written or counted.
    let manifest = writer.finish().unwrap();
    assert_eq!(manifest.counts.depth, 0);
    assert!(!dir.join("depth").exists());
    assert!(validate(&dir).is_empty());
}

#[test]
fn read_depth_checks_the_file() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("ds");
    let (dataset, step) = one_step_with_depth(&dir, &[1.0; 16]);
    // An RGB frame is not a depth image; a depth image of another camera has the wrong size.
    let err = dataset.read_depth(&step.frames[1], 1).unwrap_err().to_string();
    assert_contains(&err, &["frames/ep-0/00000_left.png", "Rgb8", "16-bit grey"]);
    let err = dataset.read_depth(&step.depth[1], 0).unwrap_err().to_string();
    assert_contains(&err, &["depth/ep-0/00000_left.png", "is (4, 4); camera \"front\" is 8x6"]);
    assert_contains(&dataset.read_depth(&step.depth[1], 7).unwrap_err().to_string(), &["camera 7"]);
    assert_contains(
        &dataset.read_depth("../../etc/passwd", 0).unwrap_err().to_string(),
        &["not a relative path inside"],
    );
    assert_contains(
        &dataset.read_depth("depth/none.png", 0).unwrap_err().to_string(),
        &["depth/none.png", "cannot open"],
    );
}

#[test]
fn validate_checks_depth_files_and_their_count() {
    let (_tmp, dir) = fixture();
    // An 8-bit depth image, a 16-bit one of the wrong size, and one missing.
    image::GrayImage::new(8, 6).save(dir.join("depth/ep-000/00000_front.png")).unwrap();
    image::ImageBuffer::<image::Luma<u16>, _>::new(3, 3)
        .save(dir.join("depth/ep-001/00000_front.png"))
        .unwrap();
    fs::remove_file(dir.join("depth/ep-002/00001_left.png")).unwrap();
    let problems: Vec<String> = validate(&dir).iter().map(ToString::to_string).collect();
    let expect = [
        "episode ep-000 step 0: depth \"depth/ep-000/00000_front.png\" is L8; a depth image is 16-bit grey",
        "episode ep-001 step 0: depth \"depth/ep-001/00000_front.png\" is (3, 3); camera \"front\" is 8x6",
        "episode ep-002 step 1: depth file \"depth/ep-002/00001_left.png\" is missing",
        "counts depth is 18, but 17 were found",
    ];
    for e in expect {
        assert!(problems.iter().any(|p| p.contains(e) && p.contains("ds/")), "{e:?} not in {problems:#?}");
    }
    assert_eq!(problems.len(), expect.len(), "{problems:#?}");
}

/// Turns a version-2 dataset into the version-1 one it would have been: no depth anywhere.
fn make_version_1(dir: &Path) {
    rewrite(&dir.join("manifest.json"), |t| {
        let t = t.replacen("\"version\": 2", "\"version\": 1", 1);
        t.lines().filter(|l| !l.trim_start().starts_with("\"depth\":")).map(|l| format!("{l}\n")).collect()
    });
    rewrite(&dir.join("episodes.jsonl"), |mut t| {
        while let Some(start) = t.find(",\"depth\":[") {
            let end = start + t[start..].find(']').unwrap();
            t.replace_range(start..=end, "");
        }
        t
    });
    fs::remove_dir_all(dir.join("depth")).unwrap();
}

#[test]
fn version_1_datasets_are_read() {
    let (tmp, dir) = fixture();
    let original = fs::read_to_string(dir.join("episodes.jsonl")).unwrap();
    make_version_1(&dir);
    let (dataset, episodes, qa) = read_back(&dir);
    assert_eq!((dataset.manifest().version, dataset.manifest().counts.depth), (1, 0));
    assert_eq!((episodes.len(), qa.len()), (3, 3));
    for (e, episode) in episodes.iter().enumerate() {
        for (s, step) in episode.steps.iter().enumerate() {
            assert!(step.depth.is_empty());
            assert!(dataset.read_step_depth(step).unwrap().is_empty());
            let frames = dataset.load_step_frames(step).unwrap();
            assert_eq!(frames[1], frame(&cameras()[1], (e * 10 + s) as u8));
        }
    }
    assert!(validate(&dir).is_empty(), "{:?}", validate(&dir));
    // A version-1 dataset appends onto a version-2 one.
    let both = tmp.path().join("both");
    let mut writer = DatasetWriter::create(&both, spec(4)).unwrap();
    writer.append(&dataset).unwrap();
    let manifest = writer.finish().unwrap();
    assert_eq!((manifest.version, manifest.counts.depth, manifest.counts.episodes), (2, 0, 3));
    assert!(validate(&both).is_empty());

    // A version-1 record that carries depth is refused, naming the line.
    let second = original.lines().nth(1).unwrap().to_owned();
    assert!(second.contains("\"depth\":["));
    rewrite(&dir.join("episodes.jsonl"), |t| {
        let mut lines: Vec<String> = t.lines().map(str::to_owned).collect();
        lines[1] = second;
        lines.join("\n") + "\n"
    });
    assert_contains(
        &episode_error(&dir),
        &[
            "episodes.jsonl",
            "line 2",
            "episode ep-001 step 0",
            "has `depth`",
            "version-1 dataset has no depth",
        ],
    );
    // So is a version-1 manifest that counts depth files.
    rewrite(&dir.join("manifest.json"), |t| {
        t.replacen("\"frames\": 24,", "\"frames\": 24, \"depth\": 4,", 1)
    });
    assert_contains(
        &open_error(&dir),
        &["manifest.json", "counts.depth", "is 4", "version-1 dataset has no depth"],
    );
}
