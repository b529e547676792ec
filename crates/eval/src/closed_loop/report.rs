//! The closed-loop report: metrics per task and over all episodes, laid out like the paper's
//! tables (SR, SPL, NE, OS, nDTW, Cost, SNS, and the occupancy IoU of policies that predict it).

use std::collections::BTreeMap;

use serde_json::{Map, Value, json};

use super::record::ClosedLoopRecord;
use crate::metrics::{EpisodeMetrics, aggregate};

/// The columns of the table: (report key, header).
pub const COLUMNS: [(&str, &str); 8] = [
    ("sr", "SR"),
    ("spl", "SPL"),
    ("ne", "NE"),
    ("os", "OS"),
    ("ndtw", "nDTW"),
    ("cost", "Cost"),
    ("sns", "SNS"),
    ("occupancy_iou", "IoU"),
];

fn summary(records: &[&ClosedLoopRecord]) -> Map<String, Value> {
    let per_episode: Vec<EpisodeMetrics> = records.iter().map(|r| r.metrics_input.metrics()).collect();
    let mut out = aggregate(&per_episode);
    let ious: Vec<f64> = records.iter().filter_map(|r| r.occupancy_iou).collect();
    if !ious.is_empty() {
        out.insert("occupancy_iou".into(), json!(ious.iter().sum::<f64>() / ious.len() as f64));
    }
    out
}

/// `{"policy", "split", "by_task": {task: metrics}, "all": metrics, "per_episode": [...]}`.
pub fn report(policy: &str, split: &str, records: &[ClosedLoopRecord]) -> Value {
    let mut by_task: BTreeMap<String, Vec<&ClosedLoopRecord>> = BTreeMap::new();
    for r in records {
        by_task.entry(r.task.name().to_owned()).or_default().push(r);
    }
    let all: Vec<&ClosedLoopRecord> = records.iter().collect();
    let per_episode: Vec<EpisodeMetrics> = records.iter().map(|r| r.metrics_input.metrics()).collect();
    json!({
        "policy": policy,
        "split": split,
        "by_task": by_task.iter().map(|(t, rs)| (t.clone(), Value::Object(summary(rs)))).collect::<Map<_, _>>(),
        "all": summary(&all),
        "per_episode": per_episode,
    })
}

/// The report as a text table: one row per task and one for all episodes.
pub fn table(report: &Value) -> String {
    let mut out = format!(
        "closed loop: policy {}, split {}\n{:<10} {:>8}",
        report["policy"].as_str().unwrap_or("?"),
        report["split"].as_str().unwrap_or("?"),
        "task",
        "episodes"
    );
    for (_, header) in COLUMNS {
        out += &format!(" {header:>6}");
    }
    out.push('\n');
    let mut rows: Vec<(String, &Value)> =
        report["by_task"].as_object().into_iter().flatten().map(|(t, v)| (t.clone(), v)).collect();
    rows.push(("all".into(), &report["all"]));
    for (task, metrics) in rows {
        out += &format!("{task:<10} {:>8}", metrics["episodes"].as_u64().unwrap_or(0));
        for (key, _) in COLUMNS {
            match metrics.get(key).and_then(Value::as_f64) {
                Some(v) => out += &format!(" {v:>6.3}"),
                None => out += &format!(" {:>6}", "-"),
            }
        }
        out.push('\n');
    }
    out
}
