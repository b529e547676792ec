//! Drawn rows → model inputs: prompts through the tokenizer, frames through Qwen3-VL's image
//! processor and the vision encoder (one pass per micro-batch), history frames pooled,
//! ground-truth occupancy and trajectories as tensors; a mirrored row all of it in the mirror
//! (`super::mirror`).

use anyhow::{Context, Result, bail};
use burn::prelude::*;
use data::dataset::{Dataset, TaskKind};
use image::RgbImage;
use model::qwen3vl::Visual;
use model::qwen3vl::preprocess::ImageProcessor;
use model::qwen3vl::tokenizer::Tokenizer;
use model::span_nav::{MarkedFrame, NavInput, Occupancy, QaInput, SpanNav};

use super::mirror::{mirror_dense_y, mirror_frame, mirror_point, mirror_waypoint, mirror_words};
use super::samples::{Corpus, DrawnNav};
use model::span_nav::{nav_prefix, nav_suffix, qa_prompt, step_goal};

/// What turns rows into inputs.
pub struct Inputs<'a> {
    pub dataset: &'a Dataset,
    pub corpus: &'a Corpus,
    pub tokenizer: &'a Tokenizer,
    pub processor: &'a ImageProcessor,
    pub no_occupancy: &'a [TaskKind],
}

/// A navigation micro-batch.
pub struct NavBatch {
    pub inputs: Vec<NavInput>,
    pub occupancy: Option<Occupancy>,
    /// `[B, M, 3]` ground-truth trajectories.
    pub trajectories: Tensor<3>,
}

fn encode(tokenizer: &Tokenizer, text: &str) -> Result<Vec<u32>> {
    Ok(tokenizer.encode(text)?)
}

impl Inputs<'_> {
    fn preprocess(&self, images: &[RgbImage], device: &Device) -> Result<Visual> {
        Ok(self.processor.preprocess(images)?.to_visual(device))
    }

    /// The navigation micro-batch of `drawn` rows.
    pub fn nav(&self, model: &SpanNav, drawn: &[DrawnNav], device: &Device) -> Result<NavBatch> {
        let cameras = self.dataset.manifest().cameras.len();
        if cameras != model.config.views {
            bail!(
                "dataset {} has {cameras} cameras, but `span_nav.views` = {}",
                self.dataset.root().display(),
                model.config.views
            );
        }
        let mut visuals = Vec::with_capacity(drawn.len());
        for d in drawn {
            let episode = &self.corpus.episodes[d.row.episode];
            let mut images = Vec::new();
            for &s in d.history.iter().chain([&d.row.step]) {
                images.extend(self.dataset.load_step_frames(&episode.steps[s])?);
            }
            if d.mirrored {
                images = images.iter().map(mirror_frame).collect();
            }
            visuals.push(self.preprocess(&images, device)?);
        }
        let encoded = model.encode_frames(&visuals.iter().collect::<Vec<_>>())?;
        let mut inputs = Vec::with_capacity(drawn.len());
        let mut trajectory_values = Vec::new();
        let (mut rows, mut samples) = (Vec::new(), Vec::new());
        for (r, (d, tokens)) in drawn.iter().zip(encoded).enumerate() {
            let episode = &self.corpus.episodes[d.row.episode];
            let steps: Vec<usize> = d.history.iter().copied().chain([d.row.step]).collect();
            let frames = tokens
                .iter()
                .enumerate()
                .map(|(k, t)| {
                    let age = d.row.step - steps[k / cameras];
                    let tokens = if age > 0 { model.pool(t) } else { t.clone() };
                    MarkedFrame { tokens, view: k % cameras, age }
                })
                .collect();
            let step = &episode.steps[d.row.step];
            let goal = step_goal(model.config.goal_each_step, episode.task, episode.goal, &step.pose);
            let (instruction, goal) = if d.mirrored {
                (mirror_words(&episode.instruction), goal.map(mirror_point))
            } else {
                (episode.instruction.clone(), goal)
            };
            inputs.push(NavInput {
                prefix: encode(self.tokenizer, &nav_prefix(&instruction))?,
                frames,
                suffix: encode(self.tokenizer, &nav_suffix(goal))?,
            });
            trajectory_values.extend(step.trajectory.waypoints.iter().flat_map(|w| {
                let waypoint = [w.x as f32, w.y as f32, w.theta as f32];
                if d.mirrored { mirror_waypoint(waypoint) } else { waypoint }
            }));
            if let Some(sample) = self.corpus.occupancy(d.row, self.no_occupancy) {
                rows.push(r);
                samples.push(sample);
            }
        }
        let m = model.config.waypoints;
        let trajectories = Tensor::from_data(TensorData::new(trajectory_values, [drawn.len(), m, 3]), device);
        let occupancy = if samples.is_empty() {
            None
        } else {
            let [z, x, y] = self.dataset.manifest().grid.shape_zxy();
            let mut dense = vec![0.0f32; samples.len() * z * x * y];
            self.dataset.occupancy_dense_batch(&samples, &mut dense)?;
            for (grid, &r) in dense.chunks_exact_mut(z * x * y).zip(&rows) {
                if drawn[r].mirrored {
                    mirror_dense_y(grid, y);
                }
            }
            let grids = Tensor::from_data(TensorData::new(dense, [samples.len(), z, x, y]), device);
            Some(Occupancy { grids, rows })
        };
        Ok(NavBatch { inputs, occupancy, trajectories })
    }

    /// The QA micro-batch of records `indices`.
    pub fn qa(&self, model: &SpanNav, indices: &[usize], device: &Device) -> Result<Vec<QaInput>> {
        let mut rows = Vec::with_capacity(indices.len());
        for &i in indices {
            let record = &self.corpus.qa[i];
            let images = record
                .frames
                .iter()
                .map(|f| self.dataset.load_frame(f, 0))
                .collect::<Result<Vec<_>, _>>()
                .with_context(|| format!("qa record {}", record.qa_id))?;
            rows.push((images, record.question.clone(), record.answer.clone()));
        }
        self.qa_rows(model, rows, device)
    }

    /// QA inputs of `(frames, question, answer)` rows: the frames encoded in one vision pass,
    /// the texts in the QA prompt (`qa_prompt`).
    pub fn qa_rows(
        &self,
        model: &SpanNav,
        rows: Vec<(Vec<RgbImage>, String, String)>,
        device: &Device,
    ) -> Result<Vec<QaInput>> {
        let visuals =
            rows.iter().map(|(images, _, _)| self.preprocess(images, device)).collect::<Result<Vec<_>>>()?;
        let encoded = model.encode_frames(&visuals.iter().collect::<Vec<_>>())?;
        rows.iter()
            .zip(encoded)
            .map(|((_, question, answer), frames)| {
                let (question, suffix, answer) = qa_prompt(question, answer);
                Ok(QaInput {
                    question: encode(self.tokenizer, &question)?,
                    frames,
                    suffix: encode(self.tokenizer, &suffix)?,
                    answer: encode(self.tokenizer, &answer)?,
                })
            })
            .collect()
    }
}
