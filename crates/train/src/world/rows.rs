//! World pretraining's rows and how they are drawn. A **frame row** is a training step's
//! current frames (every camera, full resolution) in the navigation prompt, labelled with each
//! vision patch's log-depth (`targets::patch_log_depth`), the bird's-eye occupancy of the
//! step's crop (`targets::bev_cells`) and the goal its prompt states (`targets::goal_features`).
//! A **grounding row** shows a VLN instruction beside `grounding_frames` frames of a walk, its
//! own or another VLN episode's (even odds), and is answered `yes` or `no` through the LM head.
//! QA rows are the dataset's.
//!
//! Like the stages' mixer (`span::samples`), the rows of step `s` are a pure function of
//! `(seed, s)`, so `--resume` reproduces the uninterrupted run.

use anyhow::{Context, Result, bail};
use burn::prelude::*;
use data::dataset::{Dataset, TaskKind};
use data::rng::Rng;
use model::span_nav::{FrameRow, QaInput, SpanNav, nav_prefix, nav_suffix, step_goal};

use super::targets::{bev_cells, bev_len, goal_features, patch_log_depth};
use crate::span::batch::Inputs;
use crate::span::samples::{Corpus, NavRow};

/// What a frame micro-batch feeds the model and its targets.
pub struct FrameBatch {
    pub rows: Vec<FrameRow>,
    /// `[T, merge²]`: the log-depth of each patch of every visual token of the batch, row by row,
    /// frame by frame, token by token.
    pub depth: Tensor<2>,
    /// The bird's-eye cells `[A, cells]` of the rows with an occupancy label, and those rows.
    pub bev: Option<(Tensor<2>, Vec<usize>)>,
    /// The goal features `[G, 3]` (`targets::goal_features`) of the rows whose prompt restates a
    /// goal (goal-conditioned tasks with `span_nav.goal_each_step`), and those rows.
    pub goal: Option<(Tensor<2>, Vec<usize>)>,
}

/// The steps a frame row can be drawn from, and the VLN episodes a grounding row can show.
pub struct WorldRows {
    pub steps: Vec<NavRow>,
    pub vln: Vec<usize>,
}

impl WorldRows {
    /// Every step of `corpus` (of `dataset`; they must all carry depth) and its VLN episodes.
    pub fn new(dataset: &Dataset, corpus: &Corpus) -> Result<Self> {
        let mut steps: Vec<NavRow> = corpus.by_task.values().flatten().copied().collect();
        steps.sort_by_key(|r| (r.episode, r.step));
        let cameras = dataset.manifest().cameras.len();
        for row in &steps {
            let episode = &corpus.episodes[row.episode];
            if episode.steps[row.step].depth.len() != cameras {
                bail!(
                    "dataset {}: episode {} step {} has no depth for its {cameras} camera(s); world pretraining \
                     needs depth on every step (dataset format v2, which `data generate` writes)",
                    dataset.root().display(),
                    episode.episode_id,
                    row.step
                );
            }
        }
        let vln = (0..corpus.episodes.len()).filter(|&e| corpus.episodes[e].task == TaskKind::Vln).collect();
        Ok(Self { steps, vln })
    }

    /// `count` frame rows.
    pub fn draw_frames(&self, count: usize, rng: &mut Rng) -> Vec<NavRow> {
        (0..count).map(|_| self.steps[rng.below(self.steps.len() as u64) as usize]).collect()
    }

    /// `count` grounding rows: (instruction episode, walk episode); none with fewer than two VLN
    /// episodes.
    pub fn draw_grounding(&self, count: usize, rng: &mut Rng) -> Vec<(usize, usize)> {
        if self.vln.len() < 2 {
            return Vec::new();
        }
        let n = self.vln.len() as u64;
        (0..count)
            .map(|_| {
                let i = rng.below(n) as usize;
                let walk = if rng.chance(0.5) {
                    i
                } else {
                    // Another episode, uniformly among the rest.
                    (i + 1 + rng.below(n - 1) as usize) % self.vln.len()
                };
                (self.vln[i], self.vln[walk])
            })
            .collect()
    }
}

/// The question of a grounding row.
pub fn grounding_question(instruction: &str) -> String {
    format!("Instruction: {instruction}\nDoes this walk follow the instruction?")
}

/// The answer of a grounding row.
pub fn grounding_answer(matches: bool) -> &'static str {
    if matches { "yes" } else { "no" }
}

/// `count` steps evenly spaced over `0..len`, first and last included.
pub fn spaced_steps(len: usize, count: usize) -> Vec<usize> {
    if count <= 1 || len <= 1 {
        return vec![0; count.min(1)];
    }
    (0..count).map(|k| ((k * (len - 1)) as f64 / (count - 1) as f64).round() as usize).collect()
}

impl Inputs<'_> {
    /// The frame micro-batch of `rows`: their frames encoded, depth, bird's-eye and goal targets.
    pub fn frames(
        &self,
        model: &SpanNav,
        rows: &[NavRow],
        bev_pool: usize,
        device: &Device,
    ) -> Result<FrameBatch> {
        let cameras = &self.dataset.manifest().cameras;
        let merge = model.vlm.config.vision.spatial_merge_size;
        let mut visuals = Vec::with_capacity(rows.len());
        let mut depth_values = Vec::new();
        for row in rows {
            let episode = &self.corpus.episodes[row.episode];
            let step = &episode.steps[row.step];
            let images = self.dataset.load_step_frames(step)?;
            let pixels = self.processor.preprocess(&images)?;
            for (c, (path, grid)) in step.depth.iter().zip(&pixels.grids).enumerate() {
                let depth = self
                    .dataset
                    .read_depth(path, c)
                    .with_context(|| format!("episode {} step {}", episode.episode_id, row.step))?;
                let camera = &cameras[c];
                depth_values.extend(patch_log_depth(
                    &depth,
                    camera.width as usize,
                    camera.height as usize,
                    [grid[1], grid[2]],
                    merge,
                ));
            }
            visuals.push(pixels.to_visual(device));
        }
        let encoded = model.encode_frames(&visuals.iter().collect::<Vec<_>>())?;
        let mut inputs = Vec::with_capacity(rows.len());
        let (mut samples, mut labelled) = (Vec::new(), Vec::new());
        let (mut goals, mut goal_rows) = (Vec::new(), Vec::new());
        for (r, (row, frames)) in rows.iter().zip(encoded).enumerate() {
            let episode = &self.corpus.episodes[row.episode];
            let step = &episode.steps[row.step];
            let goal = step_goal(model.config.goal_each_step, episode.task, episode.goal, &step.pose);
            inputs.push(FrameRow {
                prefix: self.tokenizer.encode(&nav_prefix(&episode.instruction))?,
                frames,
                suffix: self.tokenizer.encode(&nav_suffix(goal))?,
            });
            if let Some(g) = goal {
                goals.extend(goal_features(g));
                goal_rows.push(r);
            }
            if let Some(sample) = step.occupancy {
                samples.push(sample);
                labelled.push(r);
            }
        }
        let patches = merge * merge;
        let tokens = depth_values.len() / patches;
        let depth = Tensor::from_data(TensorData::new(depth_values, [tokens, patches]), device);
        let bev = if samples.is_empty() {
            None
        } else {
            let shape = self.dataset.manifest().grid.shape_zxy();
            let voxels: usize = shape.iter().product();
            let mut dense = vec![0.0f32; samples.len() * voxels];
            self.dataset.occupancy_dense_batch(&samples, &mut dense)?;
            let cells: Vec<f32> =
                dense.chunks_exact(voxels).flat_map(|g| bev_cells(g, shape, bev_pool)).collect();
            let n = bev_len(shape, bev_pool);
            Some((Tensor::from_data(TensorData::new(cells, [samples.len(), n]), device), labelled))
        };
        let goal = (!goal_rows.is_empty())
            .then(|| (Tensor::from_data(TensorData::new(goals, [goal_rows.len(), 3]), device), goal_rows));
        Ok(FrameBatch { rows: inputs, depth, bev, goal })
    }

    /// The grounding micro-batch of `(instruction episode, walk episode)` pairs, `frames` frames
    /// of the walk's first camera each.
    pub fn grounding(
        &self,
        model: &SpanNav,
        pairs: &[(usize, usize)],
        frames: usize,
        device: &Device,
    ) -> Result<Vec<QaInput>> {
        let mut rows = Vec::with_capacity(pairs.len());
        for &(instruction, walk) in pairs {
            let episode = &self.corpus.episodes[walk];
            let images = spaced_steps(episode.steps.len(), frames)
                .into_iter()
                .map(|s| self.dataset.load_frame(&episode.steps[s].frames[0], 0))
                .collect::<Result<Vec<_>, _>>()
                .with_context(|| format!("episode {}", episode.episode_id))?;
            let question = grounding_question(&self.corpus.episodes[instruction].instruction);
            rows.push((images, question, grounding_answer(instruction == walk).to_owned()));
        }
        self.qa_rows(model, rows, device)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spaced_steps_cover_the_walk_from_start_to_end() {
        assert_eq!(spaced_steps(10, 4), vec![0, 3, 6, 9]);
        assert_eq!(spaced_steps(5, 1), vec![0]);
        assert_eq!(spaced_steps(1, 3), vec![0]);
        assert_eq!(spaced_steps(3, 5), vec![0, 1, 1, 2, 2]);
    }

    #[test]
    fn grounding_draws_match_half_the_time_and_never_pair_otherwise_with_itself() {
        let rows = WorldRows { steps: Vec::new(), vln: vec![2, 5, 7] };
        let mut rng = Rng::new(1);
        let pairs = rows.draw_grounding(2000, &mut rng);
        let same = pairs.iter().filter(|(a, b)| a == b).count();
        assert!((900..1100).contains(&same), "{same} of 2000 matched");
        assert!(pairs.iter().all(|(a, b)| rows.vln.contains(a) && rows.vln.contains(b)));
        // Each other episode is drawn as a mismatch.
        for (i, w) in [(2, 5), (2, 7), (5, 2), (7, 5)] {
            assert!(pairs.contains(&(i, w)), "({i}, {w}) never drawn");
        }
        let alone = WorldRows { steps: Vec::new(), vln: vec![3] };
        assert!(alone.draw_grounding(4, &mut rng).is_empty());
    }
}
