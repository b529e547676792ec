//! Open-loop evaluation (`eval open-loop`): a planner walks a dataset split's recorded episodes
//! step by step (the recorded frames, and the goal restated as in training) and every plan is
//! scored against the step's label with `L_act`, the training loss of one row: `‖T_GT − T‖²`
//! over `(x, y, θ)` (metres, radians), averaged over the waypoints. Next to it stands the score
//! of the split's mean label trajectory, which is what a policy that ignores its inputs can at
//! best achieve: a model whose plans do not depend on what it sees scores no better than that.
//! Scores are means over steps, for the whole split and per task. Beside them stand the stop
//! decisions: the closed loop's stop rule ([`plan_stops`]) applied to each label, and to each plan
//! (or the model's own stop output, `action_head.stop`, where it has one), so
//! that a policy that never stops where the labels do (it hovers at the goal) or stops where they
//! do not (at the first plan of an instruction it cannot read) shows it here.

use std::collections::BTreeMap;

use anyhow::{Context, Result, bail};
use data::dataset::{Dataset, EpisodeRecord, StepRecord};
use image::RgbImage;
use model::span_nav::{Bundle, PlannerSession, nav_prefix, step_suffix};
use serde::Serialize;

use crate::closed_loop::config::plan_stops;
use crate::closed_loop::policy::episode_seed;

/// A plan or a label: `(x, y, θ)` per waypoint in the robot frame.
pub type Waypoints = Vec<[f64; 3]>;

/// A policy's plan at a recorded step, with its own stop decision where it has one.
#[derive(Debug, Clone, PartialEq)]
pub struct StepPlan {
    pub waypoints: Waypoints,
    /// `None`: the stop rule on the plan's length decides.
    pub stop: Option<bool>,
}

impl From<Waypoints> for StepPlan {
    fn from(waypoints: Waypoints) -> Self {
        Self { waypoints, stop: None }
    }
}

/// `L_act` of one plan: `‖plan − label‖²` summed over `(x, y, θ)`, averaged over the waypoints.
pub fn act_loss(plan: &[[f64; 3]], label: &[[f64; 3]]) -> f64 {
    let sum: f64 =
        plan.iter().zip(label).map(|(p, l)| (0..3).map(|k| (p[k] - l[k]).powi(2)).sum::<f64>()).sum();
    sum / label.len() as f64
}

/// An episode's labels, one per recorded step.
pub fn labels(episode: &EpisodeRecord) -> Vec<Waypoints> {
    episode
        .steps
        .iter()
        .map(|s| s.trajectory.waypoints.iter().map(|w| [w.x, w.y, w.theta]).collect())
        .collect()
}

/// The element-wise mean of equally long trajectories (the constant plan with the least mean
/// `L_act` over them). Empty for no trajectories.
pub fn mean_trajectory(trajectories: &[&Waypoints]) -> Waypoints {
    let Some(first) = trajectories.first() else { return Vec::new() };
    let n = trajectories.len() as f64;
    (0..first.len())
        .map(|k| std::array::from_fn(|c| trajectories.iter().map(|t| t[k][c]).sum::<f64>() / n))
        .collect()
}

/// Whether a plan or label stops under the closed loop's rule (its last waypoint within
/// `stop_distance` metres of the robot).
fn stops(waypoints: &[[f64; 3]], stop_distance: f64) -> bool {
    plan_stops(waypoints.last().map(|w| [w[0], w[1]]), stop_distance)
}

/// Mean `L_act` over a set of steps, the planner's and the split's mean trajectory's, and the
/// planner's stop decisions against the labels'.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct OpenLoopScore {
    pub steps: usize,
    pub l_act: f64,
    pub l_act_mean_trajectory: f64,
    /// Steps whose label is a stop.
    pub stop_labels: usize,
    /// ... at which the plan stops too.
    pub stops_at_stop_labels: usize,
    /// Steps whose label is not a stop but whose plan is.
    pub stops_elsewhere: usize,
}

impl OpenLoopScore {
    fn add(&mut self, planned: f64, mean: f64, label_stops: bool, plan_stops: bool) {
        // Running means, so that the fields are means at every point.
        self.steps += 1;
        let n = self.steps as f64;
        self.l_act += (planned - self.l_act) / n;
        self.l_act_mean_trajectory += (mean - self.l_act_mean_trajectory) / n;
        self.stop_labels += usize::from(label_stops);
        self.stops_at_stop_labels += usize::from(label_stops && plan_stops);
        self.stops_elsewhere += usize::from(!label_stops && plan_stops);
    }

    /// The fraction of stop labels at which the plan stops too (NaN without stop labels).
    pub fn stop_recall(&self) -> f64 {
        self.stops_at_stop_labels as f64 / self.stop_labels as f64
    }

    /// The fraction of other steps at which the plan stops (NaN when every label stops).
    pub fn false_stop_rate(&self) -> f64 {
        self.stops_elsewhere as f64 / (self.steps - self.stop_labels) as f64
    }
}

/// `eval open-loop`'s report (`report.json`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct OpenLoopReport {
    pub split: String,
    pub episodes: usize,
    pub all: OpenLoopScore,
    pub by_task: BTreeMap<String, OpenLoopScore>,
}

/// Scores `plan_episode` (one plan per recorded step of the episode it is given) on `episodes`,
/// the records of split `split`; a label stops when its last waypoint lies within
/// `stop_distance` metres of the robot, and so does a plan without its own stop decision.
pub fn score<P: Into<StepPlan>>(
    split: &str,
    episodes: &[EpisodeRecord],
    stop_distance: f64,
    mut plan_episode: impl FnMut(&EpisodeRecord) -> Result<Vec<P>>,
) -> Result<OpenLoopReport> {
    if episodes.is_empty() {
        bail!("split {split:?} has no episodes to score");
    }
    let per_episode: Vec<Vec<Waypoints>> = episodes.iter().map(labels).collect();
    let mean = mean_trajectory(&per_episode.iter().flatten().collect::<Vec<_>>());
    let (mut all, mut by_task) = (OpenLoopScore::default(), BTreeMap::<String, OpenLoopScore>::new());
    for (episode, labels) in episodes.iter().zip(&per_episode) {
        let plans: Vec<StepPlan> = plan_episode(episode)?.into_iter().map(Into::into).collect();
        if plans.len() != labels.len() {
            bail!("episode {}: {} plans for {} steps", episode.episode_id, plans.len(), labels.len());
        }
        let task = by_task.entry(episode.task.name().to_owned()).or_default();
        for (step, (plan, label)) in plans.iter().zip(labels).enumerate() {
            if plan.waypoints.len() != label.len() {
                bail!(
                    "episode {} step {step}: a plan of {} waypoints for a label of {}",
                    episode.episode_id,
                    plan.waypoints.len(),
                    label.len()
                );
            }
            let (planned, baseline) = (act_loss(&plan.waypoints, label), act_loss(&mean, label));
            let label_stops = stops(label, stop_distance);
            let plan_stops = plan.stop.unwrap_or_else(|| stops(&plan.waypoints, stop_distance));
            all.add(planned, baseline, label_stops, plan_stops);
            task.add(planned, baseline, label_stops, plan_stops);
        }
    }
    Ok(OpenLoopReport { split: split.to_owned(), episodes: episodes.len(), all, by_task })
}

/// The episode records of `split` in `dataset`, the first `limit` of them (all when `None`); every
/// record is read and checked.
pub fn split_records(dataset: &Dataset, split: &str, limit: Option<usize>) -> Result<Vec<EpisodeRecord>> {
    let mut records = Vec::new();
    for record in dataset.episodes()? {
        let record = record?;
        if record.split == split && records.len() < limit.unwrap_or(usize::MAX) {
            records.push(record);
        }
    }
    Ok(records)
}

/// SPAN-Nav's plans for a recorded episode: one planner session (the training prompt) fed the
/// recorded frames of `dataset`, with the goal restated from each step's pose as in training.
pub fn plan_recorded(bundle: &Bundle, dataset: &Dataset, episode: &EpisodeRecord) -> Result<Vec<StepPlan>> {
    plan_with_frames(bundle, episode, |_, step| Ok(dataset.load_step_frames(step)?))
}

/// SPAN-Nav's plans for a recorded episode as `plan_recorded` makes them, with step `i`'s frames
/// (one per camera) given by `frames(i, step)` in place of the recorded ones.
pub fn plan_with_frames(
    bundle: &Bundle,
    episode: &EpisodeRecord,
    mut frames: impl FnMut(usize, &StepRecord) -> Result<Vec<RgbImage>>,
) -> Result<Vec<StepPlan>> {
    let prefix = bundle.tokenizer.encode(&nav_prefix(&episode.instruction))?;
    let mut session = PlannerSession::new(&bundle.model, prefix, episode_seed(&episode.episode_id));
    let mut plans = Vec::with_capacity(episode.steps.len());
    for (index, step) in episode.steps.iter().enumerate() {
        let frames = frames(index, step)?;
        let suffix = step_suffix(&bundle.config.span_nav, episode.task, episode.goal, &step.pose);
        let plan = session
            .step_images(&frames, &bundle.tokenizer.encode(&suffix)?, &bundle.processor)
            .with_context(|| format!("episode {} step {index}", episode.episode_id))?;
        plans.push(StepPlan {
            waypoints: plan.trajectory.iter().map(|w| w.map(f64::from)).collect(),
            stop: plan.stops(),
        });
    }
    Ok(plans)
}

/// The table `eval open-loop` prints: one row per task and one for the split.
pub fn table(report: &OpenLoopReport) -> String {
    let mut out = format!(
        "open loop: split {}, {} episodes\n{:<10} {:>6} {:>8} {:>15} {:>11} {:>11} {:>11}\n",
        report.split,
        report.episodes,
        "task",
        "steps",
        "L_act",
        "mean-traj L_act",
        "stop labels",
        "stop recall",
        "false stops"
    );
    for (task, s) in report.by_task.iter().chain([(&"all".to_owned(), &report.all)]) {
        out += &format!(
            "{task:<10} {:>6} {:>8.4} {:>15.4} {:>11} {:>11.3} {:>11.3}\n",
            s.steps,
            s.l_act,
            s.l_act_mean_trajectory,
            s.stop_labels,
            s.stop_recall(),
            s.false_stop_rate()
        );
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn act_loss_is_the_mean_over_waypoints_of_the_squared_distance() {
        let plan = [[1.0, 0.0, 0.0], [2.0, 0.0, 0.5]];
        let label = [[1.0, 1.0, 0.0], [2.0, -2.0, 0.0]];
        // (0 + 1 + 0 + 0 + 4 + 0.25) / 2
        assert!((act_loss(&plan, &label) - 2.625).abs() < 1e-12);
        assert_eq!(act_loss(&label, &label), 0.0);
    }

    #[test]
    fn the_mean_trajectory_has_the_least_loss_of_constant_plans() {
        let a = vec![[0.0, 1.0, 0.0], [1.0, 2.0, 0.5]];
        let b = vec![[2.0, -1.0, 1.0], [3.0, 0.0, -0.5]];
        let mean = mean_trajectory(&[&a, &b]);
        assert_eq!(mean, vec![[1.0, 0.0, 0.5], [2.0, 1.0, 0.0]]);
        let total = |p: &Waypoints| act_loss(p, &a) + act_loss(p, &b);
        for shifted in [vec![[1.1, 0.0, 0.5], [2.0, 1.0, 0.0]], a.clone(), b.clone()] {
            assert!(total(&mean) < total(&shifted));
        }
        assert!(mean_trajectory(&[]).is_empty());
    }
}
