//! `data import streamvln` on a StreamVLN-layout folder written here as StreamVLN's generator
//! writes one (`annotations.json`, JPEG frames under `images/<video>/rgb/`): poses integrated from
//! the actions, labels resampled from them, frames resized, one episode per instruction, and bad
//! annotations named or skipped with nothing left behind.

use std::path::Path;

use data::dataset::{Dataset, EpisodeRecord, PoseSource, TaskKind, validate};
use data::import::streamvln::{SourceWalk, StreamVlnConfig, import, write_source};
use data::pose::Pose2;
use data::trajectory::Trajectory;
use serde_json::{Value, json};

const WALKS: [SourceWalk; 2] = [
    SourceWalk {
        video: "images/sceneA_r2r_000007",
        instructions: &["Walk ahead and turn left.", "Go forward, then left."],
        actions: &[-1, 1, 1, 2, 2, 1, 1, 3],
    },
    SourceWalk {
        video: "images/sceneB_r2r_000008",
        instructions: &["Go straight."],
        actions: &[-1, 1, 1, 1, 1],
    },
];

/// `walks` at `src` in 64 × 48 frames, with `edit` applied to `annotations.json`.
fn write(src: &Path, walks: &[SourceWalk], edit: impl FnOnce(&mut Vec<Value>)) {
    write_source(src, walks, [64, 48]).unwrap();
    let path = src.join("annotations.json");
    let mut annotations: Vec<Value> = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    edit(&mut annotations);
    std::fs::write(&path, serde_json::to_string(&annotations).unwrap()).unwrap();
}

fn episodes(out: &Path) -> Vec<EpisodeRecord> {
    Dataset::open(out).unwrap().episodes().unwrap().map(Result::unwrap).collect()
}

#[test]
fn a_streamvln_folder_imports_with_integrated_poses_and_resampled_labels() {
    let tmp = tempfile::tempdir().unwrap();
    let (src, out) = (tmp.path().join("src"), tmp.path().join("out"));
    // StreamVLN writes a single instruction as a string too.
    write(&src, &WALKS, |a| a[1]["instructions"] = json!("Go straight."));
    let config = StreamVlnConfig {
        width: 32,
        height: 32,
        val_scenes: vec!["sceneB".into()],
        ..StreamVlnConfig::default()
    };
    let summary = import(&src, &out, &config, false).unwrap();
    assert_eq!(
        (summary.episodes, summary.steps, summary.frames, summary.annotated_steps),
        (3, 8 + 8 + 5, 13, 0)
    );
    assert!(summary.skipped.is_empty());
    assert!(validate(&out).is_empty(), "{:?}", validate(&out));
    let dataset = Dataset::open(&out).unwrap();
    let manifest = dataset.manifest();
    assert_eq!(manifest.poses, PoseSource::IntegratedFromActions);
    assert_eq!(
        (manifest.cameras[0].width, manifest.cameras[0].height, manifest.cameras[0].mount.z),
        (32, 32, 0.88)
    );
    let all = episodes(&out);
    assert_eq!(
        all.iter()
            .map(|e| (e.episode_id.as_str(), e.scene_id.as_str(), e.instruction.as_str()))
            .collect::<Vec<_>>(),
        [
            ("sceneA_r2r_000007-0-i0", "sceneA", "Walk ahead and turn left."),
            ("sceneA_r2r_000007-0-i1", "sceneA", "Go forward, then left."),
            ("sceneB_r2r_000008-1-i0", "sceneB", "Go straight."),
        ]
    );
    assert!(all.iter().all(|e| e.task == TaskKind::Vln));
    let splits: Vec<&str> = all.iter().map(|e| e.split.as_str()).collect();
    assert_eq!(splits, ["train", "train", "val"], "sceneB is held out");
    // Both instructions of a walk share its frames.
    assert_eq!(all[0].steps[3].frames, all[1].steps[3].frames);
    // Poses by hand: two steps of 0.25 m, two 15° turns left, two steps along 30°, one turn right.
    let a = &all[0].steps;
    let (c, s) = (30f64.to_radians().cos(), 30f64.to_radians().sin());
    let want = [
        (0.0, 0.0, 0.0),
        (0.25, 0.0, 0.0),
        (0.5, 0.0, 0.0),
        (0.5, 0.0, 15f64.to_radians()),
        (0.5, 0.0, 30f64.to_radians()),
        (0.5 + 0.25 * c, 0.25 * s, 30f64.to_radians()),
        (0.5 + 0.5 * c, 0.5 * s, 30f64.to_radians()),
        (0.5 + 0.5 * c, 0.5 * s, 15f64.to_radians()),
    ];
    for (k, (step, w)) in a.iter().zip(want).enumerate() {
        let p = step.pose;
        assert!(
            (p.x - w.0).abs() < 1e-9 && (p.y - w.1).abs() < 1e-9 && (p.yaw - w.2).abs() < 1e-9,
            "step {k}: {p:?}"
        );
        assert_eq!(step.time, k as f64);
    }
    // Labels are the generator's resampling of the poses that follow.
    let poses: Vec<Pose2> = a.iter().map(|s| s.pose).collect();
    for (k, step) in a.iter().enumerate() {
        let want = Trajectory::from_world_path(&poses[k], &poses[k..], 0.25, 8).unwrap();
        assert_eq!(step.trajectory.waypoints.len(), want.waypoints.len());
        for (got, w) in step.trajectory.waypoints.iter().zip(&want.waypoints) {
            let d = (got.x - w.x).abs().max((got.y - w.y).abs()).max((got.theta - w.theta).abs());
            assert!(d < 1e-9, "step {k}: {got:?} against {w:?}");
        }
    }
    // The straight walk: the first label's waypoints lie 0.25 m apart straight ahead up to the
    // goal 1 m away, then stay there; the goal is the last pose.
    let b = &all[2];
    let xs: Vec<f64> = b.steps[0].trajectory.waypoints.iter().map(|w| w.x).collect();
    assert!(
        xs.iter().zip([0.25, 0.5, 0.75, 1.0, 1.0, 1.0, 1.0, 1.0]).all(|(x, w)| (x - w).abs() < 1e-9),
        "{xs:?}"
    );
    assert_eq!(b.goal, Some([1.0, 0.0]));
    let frame = dataset.load_step_frames(&b.steps[0]).unwrap();
    assert_eq!(frame[0].dimensions(), (32, 32));
}

#[test]
fn bad_annotations_name_the_file_episode_and_field_or_are_skipped() {
    let tmp = tempfile::tempdir().unwrap();
    let src = tmp.path().join("codes");
    write(&src, &WALKS, |a| a[0]["actions"][4] = json!(7));
    let out = tmp.path().join("out");
    let err = import(&src, &out, &StreamVlnConfig::default(), false).unwrap_err().to_string();
    assert!(
        err.contains("annotations.json")
            && err.contains("sceneA_r2r_000007")
            && err.contains("`actions`")
            && err.contains("entry 4 is 7"),
        "{err}"
    );
    assert!(!out.exists(), "nothing is written on an error");
    // Skipped instead: the other annotation is imported.
    let summary = import(&src, &out, &StreamVlnConfig::default(), true).unwrap();
    assert_eq!((summary.episodes, summary.skipped.len()), (1, 1));
    assert!(summary.skipped[0].1.contains("entry 4 is 7"), "{summary}");
    assert_eq!(episodes(&out).len(), 1);

    // A frame missing from a video.
    let src = tmp.path().join("short");
    write(&src, &WALKS, |_| {});
    std::fs::remove_file(src.join("images/sceneB_r2r_000008/rgb/002.jpg")).unwrap();
    let err = import(&src, &tmp.path().join("short-out"), &StreamVlnConfig::default(), false)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("sceneB_r2r_000008") && err.contains("`video`") && err.contains("4 frames"),
        "{err}"
    );
    // The first walk was written before the second failed: nothing of it is left behind.
    let left: Vec<_> = std::fs::read_dir(tmp.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .filter(|n| n.contains("short-out"))
        .collect();
    assert!(left.is_empty(), "{left:?}");
    // A stop before the end, and an entry without instructions.
    let src = tmp.path().join("stops");
    let third = SourceWalk { video: "images/sceneC", instructions: &["Go."], actions: &[-1, 1] };
    write(&src, &[WALKS[0], WALKS[1], third], |a| {
        a[1]["actions"][2] = json!(0);
        a[0].as_object_mut().unwrap().remove("instructions");
    });
    let summary = import(&src, &tmp.path().join("stops-out"), &StreamVlnConfig::default(), true).unwrap();
    assert_eq!(summary.episodes, 1);
    let reasons: Vec<&str> = summary.skipped.iter().map(|(_, why)| why.as_str()).collect();
    assert!(
        reasons[0].contains("instructions") && reasons[1].contains("stop (0) before the last frame"),
        "{reasons:?}"
    );
    // Not a list at all.
    let src = tmp.path().join("object");
    std::fs::create_dir_all(&src).unwrap();
    std::fs::write(src.join("annotations.json"), "{\"video\": 1}").unwrap();
    let err = import(&src, &tmp.path().join("object-out"), &StreamVlnConfig::default(), false)
        .unwrap_err()
        .to_string();
    assert!(err.contains("annotations.json") && err.contains("JSON list"), "{err}");
}
