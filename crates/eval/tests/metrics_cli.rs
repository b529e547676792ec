//! `eval metrics` end to end: the output file's layout, and a malformed line named in the error.

use std::path::PathBuf;
use std::process::Command;

/// The repository, found from the package directory cargo gives the running test (`env!`'s is
/// the one the binary was built in, which a target directory shared with another checkout can
/// hand back unchanged). Not in `common`: this file needs nothing else of it.
fn repo() -> PathBuf {
    let package = std::env::var_os("CARGO_MANIFEST_DIR").expect("cargo test sets CARGO_MANIFEST_DIR");
    PathBuf::from(package).join("../..")
}

fn eval() -> Command {
    Command::new(env!("CARGO_BIN_EXE_eval"))
}

#[test]
fn writes_the_aggregate_and_per_episode_metrics() {
    let dir = tempfile::tempdir().unwrap();
    let episodes = dir.path().join("episodes.jsonl");
    let lines = [
        r#"{"episode_id": "a", "reference_path": [[0,0],[1,0],[2,0],[3,0]], "agent_path": [[0,0],[1,1],[2,1],[3,0]], "stopped": true}"#,
        r#"{"episode_id": "b", "reference_path": [[0,0],[10,0]], "agent_path": [[0,0],[2,0]], "stopped": true, "collisions": 3, "task": "vln"}"#,
    ];
    std::fs::write(&episodes, lines.join("\n") + "\n").unwrap();
    let out = dir.path().join("metrics.json");
    let status =
        eval().args(["metrics", "--episodes"]).arg(&episodes).arg("--out").arg(&out).status().unwrap();
    assert!(status.success());
    let json: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    let a = &json["aggregate"];
    assert_eq!(a["sr"], 0.5);
    assert_eq!(a["cost"], 1.5);
    // Episode a: success, SPL = 3 / max(3, 1 + 2·√… ) and nDTW = e^(−2/12).
    let first = &json["per_episode"][0];
    assert!((first["ndtw"].as_f64().unwrap() - 0.846482).abs() < 1e-6);
    let p = 2.0f64.sqrt() * 2.0 + 1.0;
    assert!((first["spl"].as_f64().unwrap() - 3.0 / p).abs() < 1e-12);
    assert_eq!(json["per_episode"][1]["sr"], 0.0);
    assert_eq!(json["per_episode"].as_array().unwrap().len(), 2);
}

#[test]
fn a_malformed_line_is_named() {
    let dir = tempfile::tempdir().unwrap();
    let episodes = dir.path().join("episodes.jsonl");
    let good = r#"{"episode_id": "a", "reference_path": [[0,0]], "agent_path": [[0,0]], "stopped": true}"#;
    let bad = r#"{"episode_id": "b", "reference_path": [], "agent_path": [[0,0]], "stopped": true}"#;
    std::fs::write(&episodes, format!("{good}\n\n{bad}\n")).unwrap();
    let out = dir.path().join("metrics.json");
    let output =
        eval().args(["metrics", "--episodes"]).arg(&episodes).arg("--out").arg(&out).output().unwrap();
    assert!(!output.status.success());
    let err = String::from_utf8_lossy(&output.stderr);
    assert!(err.contains("line 3") && err.contains("reference_path"), "{err}");
    assert!(!out.exists(), "nothing is written");
    std::fs::write(&episodes, format!("{good}\nnot json\n")).unwrap();
    let output =
        eval().args(["metrics", "--episodes"]).arg(&episodes).arg("--out").arg(&out).output().unwrap();
    assert!(String::from_utf8_lossy(&output.stderr).contains("line 2"));
}

#[test]
fn metrics_equal_the_independent_reference_script() {
    // `scripts/nav_metrics_reference.py` writes the episodes and its own metrics.
    let path = repo().join("tests/fixtures/nav-metrics.json");
    let fixture: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    let expected = fixture["expected"].as_array().unwrap();
    let mut successes = 0.0;
    for (episode, want) in fixture["episodes"].as_array().unwrap().iter().zip(expected) {
        let record: eval::episodes::EpisodeRecord = serde_json::from_value(episode.clone()).unwrap();
        let got = serde_json::to_value(record.metrics()).unwrap();
        for (key, value) in want.as_object().unwrap() {
            let (g, w) = (got[key].as_f64().unwrap(), value.as_f64().unwrap());
            assert!((g - w).abs() <= 1e-9 * w.abs().max(1.0), "{} {key}: {g} vs {w}", record.episode_id);
        }
        successes += want["sr"].as_f64().unwrap();
    }
    assert!(successes > 0.0 && successes < expected.len() as f64, "the fixture has successes and failures");
}
