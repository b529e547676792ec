//! `data import lerobot` on datasets written by the `lerobot` package itself (0.3.3, format v2.1,
//! and 0.4.2, v3.0; `scripts/make_import_fixtures.py lerobot`): the poses of the mapped state
//! feature, the frames from the table's image bytes or from the video (AV1 and H.264, checked
//! against the frames FFmpeg decodes), labels resampled from the poses, one episode per task; a
//! codec not decoded, a missing video, a missing feature and a bad mapping named.

use std::path::PathBuf;

use data::dataset::{Dataset, EpisodeRecord, TaskKind, validate};
use data::import::lerobot::{LeRobotMapping, PoseFormat, VIDEO_TOLERANCE_S, import};
use data::import::video::{Codec, VideoFile};

fn fixture(name: &str) -> PathBuf {
    let package = std::env::var_os("CARGO_MANIFEST_DIR").expect("cargo test sets CARGO_MANIFEST_DIR");
    PathBuf::from(package).join("../../tests/fixtures").join(name)
}

fn mapping() -> LeRobotMapping {
    LeRobotMapping { width: 32, height: 24, scene: Some("fixture".into()), ..LeRobotMapping::default() }
}

#[test]
fn datasets_written_by_lerobot_import_with_their_poses_and_frames() {
    for name in ["lerobot-v2.1", "lerobot-v3.0"] {
        imports_with_its_poses_and_frames(name);
    }
}

fn json(path: PathBuf) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap_or_else(|e| panic!("{path:?}: {e}"))
}

fn numbers(value: &serde_json::Value) -> Vec<f64> {
    value.as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect()
}

/// Imports fixture `name` and checks the episodes, poses, times and labels against its
/// `expected.json`; returns the dataset and its episodes.
fn import_and_check_poses(name: &str, out: &std::path::Path) -> (Dataset, Vec<EpisodeRecord>) {
    let expected = json(fixture(name).join("expected.json"));
    let summary = import(&fixture(name), out, &mapping(), false).unwrap();
    assert!(validate(out).is_empty(), "{:?}", validate(out));
    assert_eq!(
        (summary.episodes, summary.steps, summary.frames, summary.annotated_steps),
        (2, 11, 11, 0),
        "{summary}"
    );
    let dataset = Dataset::open(out).unwrap();
    let records: Vec<EpisodeRecord> = dataset.episodes().unwrap().map(Result::unwrap).collect();
    for (record, want) in records.iter().zip(expected["episodes"].as_array().unwrap()) {
        assert_eq!(record.instruction, want["task"].as_str().unwrap());
        assert_eq!((record.task, record.scene_id.as_str()), (TaskKind::Vln, "fixture"));
        let poses = want["poses"].as_array().unwrap();
        assert_eq!(record.steps.len(), poses.len());
        for (k, (step, pose)) in record.steps.iter().zip(poses).enumerate() {
            let pose: Vec<f64> = pose.as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
            assert_eq!([step.pose.x, step.pose.y, step.pose.yaw], pose[..], "step {k}");
            assert!((step.time - k as f64 / 10.0).abs() < 1e-6, "10 frames a second");
        }
        // The label of the first step follows the walk: forward along x.
        let w = record.steps[0].trajectory.waypoints[0];
        assert!(w.x > 0.0 && w.y.abs() < 0.1, "{w:?}");
    }
    (dataset, records)
}

fn imports_with_its_poses_and_frames(name: &str) {
    let tmp = tempfile::tempdir().unwrap();
    let (dataset, records) = import_and_check_poses(name, &tmp.path().join("out"));
    for record in &records {
        // The frames are the written ones: the red ramp across, green by frame (PNG, lossless).
        let frame = dataset.load_step_frames(&record.steps[2]).unwrap().remove(0);
        assert_eq!(frame.dimensions(), (32, 24));
        assert_eq!(frame.get_pixel(31, 5).0[..2], [255, 80]);
    }
}

/// The channel means of `frame`.
fn means(frame: &image::RgbImage) -> [f64; 3] {
    let mut sum = [0.0; 3];
    for p in frame.pixels() {
        for (total, &value) in sum.iter_mut().zip(&p.0) {
            *total += f64::from(value);
        }
    }
    sum.map(|s| s / f64::from(frame.width() * frame.height()))
}

/// Decodes every video of fixture directory `name` (its `frames.json`, written by PyAV) and checks
/// it against FFmpeg's frames: the presentation times, every frame's channel means, and every
/// pixel of the middle frame. FFmpeg's default RGB conversion (swscale's fast path) reads about
/// 1-1.5 codes darker than this one.
fn decodes_as_ffmpeg_does(name: &str, codec: Codec) {
    let reference = json(fixture(name).join("frames.json"));
    for file in reference["files"].as_array().unwrap() {
        let mut video = VideoFile::open(&fixture(name).join(file["file"].as_str().unwrap())).unwrap();
        assert_eq!(video.codec(), codec, "{name}");
        let times = numbers(&file["times"]);
        assert_eq!(video.times(), &times[..], "{name}: presentation times");
        let frames = video.frames_at(&times, VIDEO_TOLERANCE_S).unwrap();
        for (k, (frame, want)) in frames.iter().zip(file["means"].as_array().unwrap()).enumerate() {
            let (got, want) = (means(frame), numbers(want));
            for c in 0..3 {
                assert!((got[c] - want[c]).abs() < 2.0, "{name} frame {k}: means {got:?}, FFmpeg's {want:?}");
            }
        }
        let middle = &file["middle"];
        let frame = &video.frames_at(&[middle["time"].as_f64().unwrap()], VIDEO_TOLERANCE_S).unwrap()[0];
        let (mut total, mut worst) = (0.0, 0.0f64);
        for (y, row) in middle["pixels"].as_array().unwrap().iter().enumerate() {
            for (x, pixel) in row.as_array().unwrap().iter().enumerate() {
                for (c, want) in numbers(pixel).into_iter().enumerate() {
                    let d = (f64::from(frame.get_pixel(x as u32, y as u32).0[c]) - want).abs();
                    total += d;
                    worst = worst.max(d);
                }
            }
        }
        let mean = total / f64::from(frame.width() * frame.height() * 3);
        eprintln!("{name}: middle frame against FFmpeg's: mean {mean:.3}, largest {worst}");
        assert!(mean < 2.0 && worst <= 8.0, "{name}: mean {mean}, largest {worst}");
    }
}

#[test]
fn a_moving_h264_clip_decodes_as_ffmpeg_does() {
    // P-frames OpenH264 holds back: flushing it after each sample failed on this clip.
    decodes_as_ffmpeg_does("video", Codec::H264);
}

#[test]
fn video_features_decode_to_the_frames_ffmpeg_decodes() {
    for (name, codec) in [
        ("lerobot-v2.1-video", Codec::Av1),
        ("lerobot-v3.0-video", Codec::Av1),
        ("lerobot-v3.0-h264", Codec::H264),
    ] {
        decodes_as_ffmpeg_does(name, codec);
        // The import: each step's frame is the one written for it (v3.0: from the episode's
        // `from_timestamp` on), as its levels show: green 40 a frame, blue 100 an episode, the
        // red ramp across (mean 127.5), through a lossy codec (a few codes off).
        let tmp = tempfile::tempdir().unwrap();
        let (dataset, records) = import_and_check_poses(name, &tmp.path().join("out"));
        for (e, record) in records.iter().enumerate() {
            for (k, step) in record.steps.iter().enumerate() {
                let got = means(&dataset.load_step_frames(step).unwrap()[0]);
                let want = [127.5, 40.0 * k as f64, 100.0 * e as f64];
                for c in 0..3 {
                    assert!(
                        (got[c] - want[c]).abs() < 5.0,
                        "{name} episode {e} step {k}: {got:?}, written {want:?}"
                    );
                }
            }
        }
    }
}

/// A copy of fixture `name` in `dir`, `edit` applied to it.
fn edited_copy(name: &str, dir: &std::path::Path, edit: impl FnOnce(&std::path::Path)) -> PathBuf {
    fn copy_dir(from: &std::path::Path, to: &std::path::Path) {
        std::fs::create_dir_all(to).unwrap();
        for entry in std::fs::read_dir(from).unwrap().map(Result::unwrap) {
            let target = to.join(entry.file_name());
            if entry.file_type().unwrap().is_dir() {
                copy_dir(&entry.path(), &target);
            } else {
                std::fs::copy(entry.path(), target).unwrap();
            }
        }
    }
    let copy = dir.join(name);
    copy_dir(&fixture(name), &copy);
    edit(&copy);
    copy
}

#[test]
fn undecodable_videos_are_named() {
    let tmp = tempfile::tempdir().unwrap();
    let hevc = edited_copy("lerobot-v2.1-video", tmp.path(), |root| {
        let info = root.join("meta/info.json");
        let text = std::fs::read_to_string(&info)
            .unwrap()
            .replace("\"video.codec\": \"av1\"", "\"video.codec\": \"hevc\"");
        std::fs::write(info, text).unwrap();
    });
    let e = import(&hevc, &tmp.path().join("a"), &mapping(), false).unwrap_err().to_string();
    assert!(
        e.contains("info.json")
            && e.contains("`observation.images.front` is a video of codec hevc; AV1 and H.264 are decoded"),
        "{e}"
    );
    let episode = "videos/chunk-000/observation.images.front/episode_000001.mp4";
    let missing = edited_copy("lerobot-v2.1-video", &tmp.path().join("m"), |root| {
        std::fs::remove_file(root.join(episode)).unwrap()
    });
    let e = import(&missing, &tmp.path().join("b"), &mapping(), false).unwrap_err().to_string();
    assert!(
        e.contains("episode 1: feature `observation.images.front`") && e.contains("episode_000001.mp4"),
        "{e}"
    );
    let cut = edited_copy("lerobot-v2.1-video", &tmp.path().join("c"), |root| {
        let path = root.join(episode);
        let bytes = std::fs::read(&path).unwrap();
        std::fs::write(&path, &bytes[..bytes.len() / 2]).unwrap();
    });
    let e = import(&cut, &tmp.path().join("c-out"), &mapping(), false).unwrap_err().to_string();
    assert!(e.contains("episode_000001.mp4") && e.contains("overruns the file"), "{e}");
    // Skipped with --skip-bad-episodes: episode 0 imports, episode 1 is counted.
    let summary = import(&cut, &tmp.path().join("d"), &mapping(), true).unwrap();
    assert_eq!((summary.episodes, summary.skipped.len()), (1, 1), "{summary}");
    for dir in ["a", "b", "c-out"] {
        assert!(!tmp.path().join(dir).exists(), "nothing written for {dir}");
    }
}

#[test]
fn unreadable_features_and_bad_mappings_are_named() {
    let tmp = tempfile::tempdir().unwrap();
    let missing = LeRobotMapping { pose: "observation.pose".into(), ..mapping() };
    let e = import(&fixture("lerobot-v2.1"), &tmp.path().join("b"), &missing, false).unwrap_err().to_string();
    assert!(e.contains("`pose` names feature `observation.pose`, which is not in `features`"), "{e}");
    let short = LeRobotMapping { pose_format: PoseFormat::XyzQuaternion, ..mapping() };
    let e = import(&fixture("lerobot-v2.1"), &tmp.path().join("c"), &short, false).unwrap_err().to_string();
    assert!(e.contains("the mapping reads 7 floats from value 0"), "{e}");
    let bad = LeRobotMapping { hfov_degrees: 0.0, ..mapping() };
    let e = import(&fixture("lerobot-v2.1"), &tmp.path().join("d"), &bad, false).unwrap_err().to_string();
    assert!(e.contains("hfov_degrees"), "{e}");
    for dir in ["b", "c", "d"] {
        assert!(!tmp.path().join(dir).exists(), "nothing written for {dir}");
    }
}

#[test]
fn a_depth_feature_gives_occupancy_labels_where_the_depth_sees_an_obstacle() {
    // The fixture's depth is a float [24, 32] feature in metres, seen by a camera 1.25 m up and
    // pitched 30° down: the floor, and in episode 1 a box face 1.5 m ahead, 0.6 m wide.
    let mapping = LeRobotMapping {
        depth: Some("observation.depth".into()),
        hfov_degrees: 79.0,
        camera_height: 1.25,
        camera_pitch_degrees: 30.0,
        ..mapping()
    };
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("out");
    let summary = import(&fixture("lerobot-v3.0-depth"), &out, &mapping, false).unwrap();
    assert!(validate(&out).is_empty(), "{:?}", validate(&out));
    assert_eq!((summary.episodes, summary.annotated_steps), (2, 11), "{summary}");
    let dataset = Dataset::open(&out).unwrap();
    let records: Vec<EpisodeRecord> = dataset.episodes().unwrap().map(Result::unwrap).collect();
    let occupied = |record: &EpisodeRecord| {
        let grid = dataset.occupancy(record.steps[0].occupancy.unwrap()).unwrap();
        let spec = *grid.spec();
        (0..spec.voxel_count())
            .map(|i| spec.voxel_at(i))
            .filter(|&v| grid.get(v))
            .map(|v| spec.center_of(v))
            .collect::<Vec<_>>()
    };
    assert!(occupied(&records[0]).is_empty(), "the floor alone is free");
    let cells = occupied(&records[1]);
    assert!(!cells.is_empty(), "the box is labelled");
    for [x, y, _] in cells {
        assert!(
            (x - 1.5).abs() < 0.2 && y.abs() < 0.4,
            "an occupied voxel at ({x:.2}, {y:.2}), off the box face"
        );
    }
    // The depth is stored with the frames, in metres.
    let depth = dataset.read_step_depth(&records[1].steps[0]).unwrap().remove(0);
    // Along the optical axis, pitched 30° down, to the face 1.5 m ahead: 1.5 / cos 30° at the centre.
    let ahead = depth[12 * 32 + 16];
    assert!((ahead - 1.5 / 30f32.to_radians().cos()).abs() < 0.1, "the box face ahead at {ahead} m");
    // A depth feature of another shape is named.
    let wrong = LeRobotMapping { depth: Some("observation.state".into()), ..mapping.clone() };
    let e = import(&fixture("lerobot-v3.0-depth"), &tmp.path().join("bad"), &wrong, false)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("feature `observation.state` is float32 of shape [3]; the mapping's `depth` must be"),
        "{e}"
    );
}
