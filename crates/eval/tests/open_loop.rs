//! The open-loop check on a generated micro dataset: the labels score zero and the mean
//! trajectory scores its own baseline (checked by brute force), stop decisions are counted as
//! the closed loop makes them, malformed plans are refused with the episode named, and a
//! bundle's plans are scored deterministically.

mod common;

use std::path::Path;

use data::dataset::{Dataset, EpisodeRecord};
use data::generate::{DataConfig, generate};
use eval::closed_loop::ClosedLoopConfig;
use eval::open_loop::{OpenLoopReport, StepPlan, Waypoints, labels, plan_recorded, score};

/// The micro world with 3 scenes of 2 episodes (one validation scene), generated into `dir`.
fn micro(dir: &Path) -> (DataConfig, Dataset, Vec<EpisodeRecord>) {
    let mut config = DataConfig::micro();
    config.indoor_scenes = 3;
    config.test_scenes = 0;
    config.episodes_per_scene = 2;
    generate(&config, dir, &|_| {}).unwrap();
    let dataset = Dataset::open(dir).unwrap();
    let val = dataset.episodes().unwrap().map(Result::unwrap).filter(|e| e.split == "val").collect();
    (config, dataset, val)
}

/// The closed loop's default stop distance, metres.
const STOP: f64 = ClosedLoopConfig::DEFAULT_STOP_DISTANCE;

fn sum_over_tasks(report: &OpenLoopReport) -> usize {
    report.by_task.values().map(|s| s.steps).sum()
}

#[test]
fn labels_score_zero_and_the_mean_trajectory_scores_the_baseline() {
    let tmp = tempfile::tempdir().unwrap();
    let (_, _, val) = micro(&tmp.path().join("micro"));
    let steps: usize = val.iter().map(|e| e.steps.len()).sum();
    let perfect = score("val", &val, STOP, |e| Ok(labels(e))).unwrap();
    assert_eq!((perfect.episodes, perfect.all.steps, sum_over_tasks(&perfect)), (val.len(), steps, steps));
    assert_eq!(perfect.all.l_act, 0.0);

    // Brute force: the mean label per waypoint and coordinate, and its mean squared error.
    let all: Vec<Waypoints> = val.iter().flat_map(labels).collect();
    let (m, n) = (all[0].len(), all.len() as f64);
    let mut mean = vec![[0.0f64; 3]; m];
    for label in &all {
        for k in 0..m {
            for c in 0..3 {
                mean[k][c] += label[k][c] / n;
            }
        }
    }
    let mut baseline = 0.0;
    for label in &all {
        for k in 0..m {
            for c in 0..3 {
                baseline += (mean[k][c] - label[k][c]).powi(2) / (m as f64 * n);
            }
        }
    }
    assert!(baseline > 0.0);
    assert!((perfect.all.l_act_mean_trajectory - baseline).abs() < 1e-9);
    let constant = score("val", &val, STOP, |e| Ok(vec![mean.clone(); e.steps.len()])).unwrap();
    assert!((constant.all.l_act - baseline).abs() < 1e-9);
    for task in constant.by_task.values() {
        assert!((task.l_act - task.l_act_mean_trajectory).abs() < 1e-9);
    }
}

#[test]
fn stop_decisions_are_counted_against_the_labels() {
    let tmp = tempfile::tempdir().unwrap();
    let (_, _, val) = micro(&tmp.path().join("micro"));
    // Brute force: a label stops when its last waypoint lies within STOP of the robot.
    let all: Vec<Waypoints> = val.iter().flat_map(labels).collect();
    let stop_labels = all.iter().filter(|l| l.last().unwrap()[0].hypot(l.last().unwrap()[1]) < STOP).count();
    assert!(stop_labels >= val.len(), "every episode ends with a stop label");
    assert!(stop_labels < all.len());

    let perfect = score("val", &val, STOP, |e| Ok(labels(e))).unwrap();
    assert_eq!(
        (perfect.all.stop_labels, perfect.all.stops_at_stop_labels, perfect.all.stops_elsewhere),
        (stop_labels, stop_labels, 0)
    );
    assert_eq!((perfect.all.stop_recall(), perfect.all.false_stop_rate()), (1.0, 0.0));
    let per_task: usize = perfect.by_task.values().map(|s| s.stop_labels).sum();
    assert_eq!(per_task, stop_labels);

    // Standing still stops everywhere; a plan 1 m ahead never does.
    let m = all[0].len();
    let still = score("val", &val, STOP, |e| Ok(vec![vec![[0.0; 3]; m]; e.steps.len()])).unwrap();
    assert_eq!(
        (still.all.stops_at_stop_labels, still.all.stops_elsewhere),
        (stop_labels, all.len() - stop_labels)
    );
    assert_eq!(still.all.false_stop_rate(), 1.0);
    let ahead = score("val", &val, STOP, |e| Ok(vec![vec![[1.0, 0.0, 0.0]; m]; e.steps.len()])).unwrap();
    assert_eq!((ahead.all.stops_at_stop_labels, ahead.all.stops_elsewhere), (0, 0));
    assert_eq!(ahead.all.stop_recall(), 0.0);
    // A plan's own stop decision replaces the rule: standing still without stopping, and moving
    // on while deciding to stop.
    let plans = |waypoints: [f64; 3], stop| {
        move |e: &EpisodeRecord| {
            Ok(vec![StepPlan { waypoints: vec![waypoints; m], stop: Some(stop) }; e.steps.len()])
        }
    };
    let waits = score("val", &val, STOP, plans([0.0; 3], false)).unwrap();
    assert_eq!((waits.all.stops_at_stop_labels, waits.all.stops_elsewhere), (0, 0));
    let decides = score("val", &val, STOP, plans([1.0, 0.0, 0.0], true)).unwrap();
    assert_eq!(decides.all.stops_elsewhere, all.len() - stop_labels);
    assert_eq!(decides.all.stop_recall(), 1.0);
}

#[test]
fn malformed_plans_are_refused_with_the_episode_named() {
    let tmp = tempfile::tempdir().unwrap();
    let (_, _, val) = micro(&tmp.path().join("micro"));
    let e = score("val", &val, STOP, |e| Ok(labels(e)[1..].to_vec())).unwrap_err().to_string();
    assert!(e.contains(&val[0].episode_id) && e.contains("plans for"), "{e}");
    let short = |e: &EpisodeRecord| Ok(labels(e).into_iter().map(|l| l[1..].to_vec()).collect());
    let e = score("val", &val, STOP, short).unwrap_err().to_string();
    assert!(e.contains(&format!("{} step 0", val[0].episode_id)), "{e}");
    assert!(score("test", &[], STOP, |e| Ok(labels(e))).is_err());
}

#[test]
fn a_bundle_is_scored_deterministically() {
    let tmp = tempfile::tempdir().unwrap();
    let (config, dataset, val) = micro(&tmp.path().join("micro"));
    let device = burn::prelude::Device::flex();
    let bundle = common::bundle(config.grid, config.cameras[0].clone(), tmp.path(), &device);
    let run = || score("val", &val[..1], STOP, |e| plan_recorded(&bundle, &dataset, e)).unwrap();
    let (a, b) = (run(), run());
    assert_eq!(a, b, "the same plans twice");
    assert_eq!(a.all.steps, val[0].steps.len());
    assert!(a.all.l_act.is_finite() && a.all.l_act > 0.0);
}
