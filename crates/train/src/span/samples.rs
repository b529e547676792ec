//! What a stage trains on: navigation rows (one episode step each) and QA rows from a dataset
//! split, the co-training mixer that draws them, and the prompt texts.
//!
//! **The mixer.** Batch `k` of micro-batch `j` at optimizer step `s` is a pure function of
//! `(seed, s, j)`: each navigation row picks a task with probability proportional to its
//! `mix` weight (among the tasks that have rows) and then a row of that task uniformly; each QA
//! row picks a QA record uniformly; each navigation row's history frames are drawn by
//! `span_nav::history::sample_history`. Drawing with replacement from a generator keyed by the
//! step makes `--resume` reproduce the uninterrupted run without storing a data cursor.

use std::collections::BTreeMap;

use anyhow::{Result, bail};
use data::dataset::{Dataset, EpisodeRecord, QaRecord, TaskKind};
use data::rng::Rng;
use model::span_nav::history::sample_history;
use model::span_nav::{HistoryConfig, step_goal};

use crate::config::TaskMix;

/// One episode step as a training row.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct NavRow {
    pub episode: usize,
    pub step: usize,
}

/// A navigation row drawn for a batch, with the history steps it sees (oldest first), whether
/// it is seen in the mirror (`span::mirror`) and whether its goal is redrawn at a stop.
#[derive(Debug, Clone, PartialEq)]
pub struct DrawnNav {
    pub row: NavRow,
    pub history: Vec<usize>,
    pub mirrored: bool,
    /// A stop-goal redraw (`[stage].stop_goal_redraw`): the prompt's goal `[x, y]` (robot frame,
    /// metres, before any mirroring) in place of the step's, and the label "stay where you are"
    /// (every waypoint zero) in place of its trajectory.
    pub stop_goal: Option<[f64; 2]>,
}

/// How drawn training rows are augmented (validation rows never are).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Augment {
    /// Probability that a row is seen left–right mirrored.
    pub mirror: f64,
    /// Probability that a stop-labelled row of a goal-conditioned task has its goal redrawn
    /// uniformly within `stop_radius` of the robot, at any bearing.
    pub stop_goal_redraw: f64,
    /// Metres: a label is a stop when its last waypoint lies closer than this to the robot
    /// (`action_head.stop_radius`), and a redrawn goal lies within it.
    pub stop_radius: f64,
}

/// The rows of one split.
pub struct Corpus {
    pub episodes: Vec<EpisodeRecord>,
    pub qa: Vec<QaRecord>,
    /// Navigation rows per task.
    pub by_task: BTreeMap<TaskKind, Vec<NavRow>>,
}

impl Corpus {
    /// The rows of `split`; with `annotated_only`, only steps with an occupancy label whose task
    /// may use it.
    pub fn load(
        dataset: &Dataset,
        split: &str,
        annotated_only: bool,
        no_occupancy: &[TaskKind],
    ) -> Result<Self> {
        let mut episodes = Vec::new();
        for record in dataset.episodes()? {
            let record = record?;
            if record.split == split {
                episodes.push(record);
            }
        }
        let mut qa = Vec::new();
        for record in dataset.qa()? {
            let record = record?;
            if record.split == split {
                qa.push(record);
            }
        }
        let mut by_task: BTreeMap<TaskKind, Vec<NavRow>> = BTreeMap::new();
        for (e, episode) in episodes.iter().enumerate() {
            let labelled = !no_occupancy.contains(&episode.task);
            for (s, step) in episode.steps.iter().enumerate() {
                if !annotated_only || (labelled && step.occupancy.is_some()) {
                    by_task.entry(episode.task).or_default().push(NavRow { episode: e, step: s });
                }
            }
        }
        if by_task.is_empty() {
            bail!(
                "{}: split `{split}` has no {}navigation steps",
                dataset.root().display(),
                if annotated_only { "occupancy-annotated " } else { "" }
            );
        }
        Ok(Self { episodes, qa, by_task })
    }

    /// The occupancy sample of a row, unless absent or its task's labels are unused.
    pub fn occupancy(&self, row: NavRow, no_occupancy: &[TaskKind]) -> Option<u64> {
        let episode = &self.episodes[row.episode];
        if no_occupancy.contains(&episode.task) { None } else { episode.steps[row.step].occupancy }
    }

    /// All text a tokenizer should know: instructions, the goals restated at each step of
    /// goal-conditioned episodes (`model::span_nav::prompt`), questions and answers.
    pub fn texts(&self) -> Vec<String> {
        let mut texts: Vec<String> = self.episodes.iter().map(|e| e.instruction.clone()).collect();
        for e in &self.episodes {
            texts.extend(
                e.steps
                    .iter()
                    .filter_map(|s| step_goal(true, e.task, e.goal, &s.pose))
                    .map(data::generate::goal_update),
            );
        }
        for q in &self.qa {
            texts.push(q.question.clone());
            texts.push(q.answer.clone());
        }
        texts
    }

    fn task_weight(mix: &TaskMix, task: TaskKind) -> f64 {
        match task {
            TaskKind::PointGoal => mix.pointgoal,
            TaskKind::Vln => mix.vln,
            TaskKind::Urban => mix.urban,
        }
    }

    /// The tasks that can be drawn and their weights.
    pub fn weighted_tasks(&self, mix: &TaskMix) -> Result<Vec<(TaskKind, f64)>> {
        let tasks: Vec<(TaskKind, f64)> =
            self.by_task.keys().map(|&t| (t, Self::task_weight(mix, t))).filter(|&(_, w)| w > 0.0).collect();
        if tasks.is_empty() {
            bail!(
                "key `mix`: every task with rows ({:?}) has weight 0",
                self.by_task.keys().collect::<Vec<_>>()
            );
        }
        Ok(tasks)
    }

    /// Whether `row` is a stop of a goal-conditioned episode: its label's last waypoint closer than
    /// `radius` to the robot (`losses::stop_labels`' rule), and a goal to restate.
    pub fn stops_near_goal(&self, row: NavRow, radius: f64) -> bool {
        let episode = &self.episodes[row.episode];
        let last = episode.steps[row.step].trajectory.waypoints.last().map(|w| [w.x, w.y]);
        episode.task.is_goal_conditioned()
            && episode.goal.is_some()
            && last.is_some_and(|l| data::trajectory::plan_stops(Some(l), radius))
    }

    /// `count` navigation rows for micro-batch `(step, micro)`, augmented by `augment`: each row
    /// mirrored with probability `augment.mirror`, and each stop of a goal-conditioned episode
    /// given a goal redrawn within the stop radius with probability `augment.stop_goal_redraw`
    /// (the robot is where the expert stops whatever the goal's bearing, since its goal lies
    /// within the stop radius). No coin is drawn for an augmentation at 0, so such draws equal
    /// those from before it existed.
    pub fn draw_nav(
        &self,
        tasks: &[(TaskKind, f64)],
        history: &HistoryConfig,
        count: usize,
        augment: &Augment,
        rng: &mut Rng,
    ) -> Vec<DrawnNav> {
        let total: f64 = tasks.iter().map(|t| t.1).sum();
        (0..count)
            .map(|_| {
                let mut pick = rng.unit() * total;
                let task = tasks.iter().find(|t| {
                    pick -= t.1;
                    pick < 0.0
                });
                let rows = &self.by_task[&task.unwrap_or(&tasks[tasks.len() - 1]).0];
                let row = rows[rng.below(rows.len() as u64) as usize];
                let seed = rng.next_u64();
                let mirrored = augment.mirror > 0.0 && rng.unit() < augment.mirror;
                let redraw = augment.stop_goal_redraw > 0.0
                    && self.stops_near_goal(row, augment.stop_radius)
                    && rng.unit() < augment.stop_goal_redraw;
                let stop_goal = redraw.then(|| {
                    // Uniform over the disc: the radius as the square root of a uniform fraction.
                    let (r, bearing) =
                        (augment.stop_radius * rng.unit().sqrt(), std::f64::consts::TAU * rng.unit());
                    [r * bearing.cos(), r * bearing.sin()]
                });
                DrawnNav {
                    row,
                    history: sample_history(row.step, history.frames, history.decay, history.floor, seed),
                    mirrored,
                    stop_goal,
                }
            })
            .collect()
    }

    /// `count` QA records (indices) for a micro-batch; none when the split has no QA.
    pub fn draw_qa(&self, count: usize, rng: &mut Rng) -> Vec<usize> {
        if self.qa.is_empty() {
            return Vec::new();
        }
        (0..count).map(|_| rng.below(self.qa.len() as u64) as usize).collect()
    }
}

/// The generator of micro-batch `micro` of optimizer step `step`.
pub fn batch_rng(seed: u64, step: u64, micro: usize) -> Rng {
    Rng::new(seed).fork(step).fork(micro as u64)
}
