//! Open-loop check of an export bundle on a dataset split: a planner session walks each episode's
//! recorded steps (their frames, and the goal restated as in training) and every plan is scored
//! against the step's label with `L_act` (mean over waypoints of `‖T_GT − T‖²`), next to the
//! score of the mean label trajectory of the split (a policy that ignores its inputs). A model
//! whose plans do not depend on what it sees scores no better than that reference.
//!
//! `cargo run --release -p eval --example open_loop -- BUNDLE DATASET SPLIT [EPISODES]`

use std::path::Path;

use anyhow::{Context, Result, bail};
use data::dataset::{Dataset, EpisodeRecord};
use model::span_nav::{PlannerSession, load_bundle, nav_prefix, step_suffix};

/// `‖a − b‖²` summed over `(x, y, θ)` and averaged over the waypoints.
fn act_loss(plan: &[[f64; 3]], label: &[[f64; 3]]) -> f64 {
    let sum: f64 =
        plan.iter().zip(label).map(|(p, l)| (0..3).map(|k| (p[k] - l[k]).powi(2)).sum::<f64>()).sum();
    sum / label.len() as f64
}

fn labels(episode: &EpisodeRecord) -> Vec<Vec<[f64; 3]>> {
    episode
        .steps
        .iter()
        .map(|s| s.trajectory.waypoints.iter().map(|w| [w.x, w.y, w.theta]).collect())
        .collect()
}

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [bundle_dir, dataset_dir, split, rest @ ..] = args.as_slice() else {
        bail!("usage: open_loop BUNDLE DATASET SPLIT [EPISODES]");
    };
    let limit = match rest {
        [] => usize::MAX,
        [n] => n.parse().with_context(|| format!("EPISODES: expected a count, got {n:?}"))?,
        _ => bail!("usage: open_loop BUNDLE DATASET SPLIT [EPISODES]"),
    };
    let device = burn::prelude::Device::flex();
    let bundle =
        load_bundle(Path::new(bundle_dir), &device).with_context(|| format!("bundle {bundle_dir}"))?;
    let dataset = Dataset::open(Path::new(dataset_dir))?;
    let mut episodes = Vec::new();
    for e in dataset.episodes()? {
        let e = e?;
        if &e.split == split && episodes.len() < limit {
            episodes.push(e);
        }
    }
    if episodes.is_empty() {
        bail!("dataset {dataset_dir} has no episodes in split {split:?}");
    }
    let per_episode: Vec<Vec<Vec<[f64; 3]>>> = episodes.iter().map(labels).collect();
    let all: Vec<&Vec<[f64; 3]>> = per_episode.iter().flatten().collect();
    let m = all[0].len();
    let mean: Vec<[f64; 3]> = (0..m)
        .map(|k| {
            let mut w = [0.0; 3];
            for label in &all {
                (0..3).for_each(|c| w[c] += label[k][c] / all.len() as f64);
            }
            w
        })
        .collect();
    let (mut model_loss, mut mean_loss) = (0.0, 0.0);
    for (episode, labels) in episodes.iter().zip(&per_episode) {
        let prefix = bundle.tokenizer.encode(&nav_prefix(&episode.instruction))?;
        let mut session = PlannerSession::new(&bundle.model, prefix, 0);
        for (step, label) in episode.steps.iter().zip(labels) {
            let frames = step
                .frames
                .iter()
                .enumerate()
                .map(|(camera, frame)| dataset.load_frame(frame, camera))
                .collect::<Result<Vec<_>, _>>()?;
            let suffix = step_suffix(&bundle.config.span_nav, episode.task, episode.goal, &step.pose);
            let suffix = bundle.tokenizer.encode(&suffix)?;
            let plan = session.step_images(&frames, &suffix, &bundle.processor)?;
            let plan: Vec<[f64; 3]> = plan.trajectory.iter().map(|w| w.map(f64::from)).collect();
            model_loss += act_loss(&plan, label);
            mean_loss += act_loss(&mean, label);
        }
    }
    let n = all.len() as f64;
    println!(
        "{split}: {} episodes, {} steps; L_act {:.4} (the split's mean trajectory: {:.4})",
        episodes.len(),
        all.len(),
        model_loss / n,
        mean_loss / n
    );
    Ok(())
}
