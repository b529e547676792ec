//! Whether a bundle's plans use its camera frames: every episode of a dataset split is planned
//! open loop (as `eval open-loop` plans it) three times, with the recorded frames, with another
//! episode's frames (the next episode of the split, step `i mod` its length, so the history is
//! another walk's too) and with uniform grey frames, and each is scored with `L_act` against the
//! labels. Per task it prints the three scores and how far the plans move, the mean distance in
//! metres between matching waypoints of the recorded-frame plans and the others.
//!
//! ```sh
//! cargo run --release -p eval --example frame_sensitivity -- runs/small/bundle data/small [val]
//! ```
//!
//! Plans that do not depend on the frames move by nothing; frames that help score better than
//! another walk's.

use std::collections::BTreeMap;
use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use data::dataset::Dataset;
use eval::open_loop::{
    StepPlan, Waypoints, act_loss, labels, plan_recorded, plan_with_frames, split_records,
};
use image::{Rgb, RgbImage};
use model::span_nav::load_bundle;

/// Sums over one task's steps.
#[derive(Default)]
struct Sums {
    steps: usize,
    /// `L_act` with the recorded, the other walk's and the grey frames.
    act: [f64; 3],
    /// Mean waypoint distance from the recorded-frame plan to the other two.
    moved: [f64; 2],
}

/// Mean distance in metres between matching waypoints of two plans.
/// The plans' waypoints, without their stop decisions.
fn waypoints(plans: Vec<StepPlan>) -> Vec<Waypoints> {
    plans.into_iter().map(|p| p.waypoints).collect()
}

fn moved(a: &Waypoints, b: &Waypoints) -> f64 {
    a.iter().zip(b).map(|(p, q)| (p[0] - q[0]).hypot(p[1] - q[1])).sum::<f64>() / a.len() as f64
}

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let (bundle, dataset, split) = match args.as_slice() {
        [bundle, dataset] => (bundle, dataset, "val"),
        [bundle, dataset, split] => (bundle, dataset, split.as_str()),
        _ => bail!("usage: frame_sensitivity BUNDLE DATASET [SPLIT]"),
    };
    let bundle = PathBuf::from(bundle);
    let loaded = load_bundle(&bundle, &burn::prelude::Device::flex())
        .with_context(|| format!("bundle {}", bundle.display()))?;
    let data = Dataset::open(&PathBuf::from(dataset))?;
    let episodes = split_records(&data, split, None)?;
    if episodes.len() < 2 {
        bail!("split {split:?} of {dataset} has {} episodes; two are needed", episodes.len());
    }
    let grey: Vec<RgbImage> = data
        .manifest()
        .cameras
        .iter()
        .map(|c| RgbImage::from_pixel(c.width, c.height, Rgb([128; 3])))
        .collect();
    let mut by_task: BTreeMap<&'static str, Sums> = BTreeMap::new();
    for (k, episode) in episodes.iter().enumerate() {
        let other = &episodes[(k + 1) % episodes.len()];
        let recorded = waypoints(plan_recorded(&loaded, &data, episode)?);
        let swapped = waypoints(plan_with_frames(&loaded, episode, |i, _| {
            Ok(data.load_step_frames(&other.steps[i % other.steps.len()])?)
        })?);
        let grey = waypoints(plan_with_frames(&loaded, episode, |_, _| Ok(grey.clone()))?);
        let labels = labels(episode);
        if let Some(label) = labels.iter().find(|l| l.len() != recorded[0].len()) {
            bail!(
                "episode {}: the bundle plans {} waypoints, the dataset's labels have {}",
                episode.episode_id,
                recorded[0].len(),
                label.len()
            );
        }
        let sums = by_task.entry(episode.task.name()).or_default();
        for (i, label) in labels.iter().enumerate() {
            sums.steps += 1;
            for (total, plan) in sums.act.iter_mut().zip([&recorded[i], &swapped[i], &grey[i]]) {
                *total += act_loss(plan, label);
            }
            sums.moved[0] += moved(&recorded[i], &swapped[i]);
            sums.moved[1] += moved(&recorded[i], &grey[i]);
        }
    }
    println!(
        "split {split}, {} episodes; L_act with the recorded / another walk's / grey frames",
        episodes.len()
    );
    println!(
        "{:<10} {:>6} {:>9} {:>9} {:>9} {:>12} {:>12}",
        "task", "steps", "recorded", "other", "grey", "moved other", "moved grey"
    );
    for (task, s) in &by_task {
        let n = s.steps as f64;
        println!(
            "{task:<10} {:>6} {:>9.4} {:>9.4} {:>9.4} {:>10.4} m {:>10.4} m",
            s.steps,
            s.act[0] / n,
            s.act[1] / n,
            s.act[2] / n,
            s.moved[0] / n,
            s.moved[1] / n
        );
    }
    Ok(())
}
