//! Drawn rows → model inputs: prompts through the tokenizer, frames through Qwen3-VL's image
//! processor and the vision encoder (one pass per micro-batch), history frames pooled,
//! ground-truth occupancy and trajectories as tensors; a mirrored row all of it in the mirror
//! (`super::mirror`).

use anyhow::{Context, Result, bail};
use burn::prelude::*;
use data::dataset::{Dataset, TaskKind};
use image::RgbImage;
use model::qwen3vl::Visual;
use model::qwen3vl::preprocess::{ImageProcessor, PixelValues};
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

/// A navigation micro-batch read from the dataset, before any tensor exists: decoded and
/// patchified frames, token ids and labels. Building it touches no model, so it can be prepared
/// on another thread while the model trains (`super::prefetch`).
#[derive(Debug, Clone, PartialEq)]
pub struct HostNav {
    /// One per row: the row's frames (history oldest first, then the current step; cameras in
    /// order within a step), each a `[1, h, w]` grid.
    pub pixels: Vec<PixelValues>,
    /// Per row, per frame: its age in steps (0 = current).
    pub ages: Vec<Vec<usize>>,
    /// Per row: the prompt's token ids before and after the frames.
    pub texts: Vec<(Vec<u32>, Vec<u32>)>,
    /// `[B · M · 3]`: the ground-truth trajectories, row-major.
    pub trajectories: Vec<f32>,
    /// The annotated rows' dense grids `[A · Z · X · Y]` and their batch rows.
    pub occupancy: Option<(Vec<f32>, Vec<usize>)>,
}

/// A QA micro-batch read from the dataset: per row, its frames and the token ids of its question,
/// the template's text before the answer, and the answer.
#[derive(Debug, Clone, PartialEq)]
pub struct HostQa {
    pub rows: Vec<HostQaRow>,
}

#[derive(Debug, Clone, PartialEq)]
pub struct HostQaRow {
    pub pixels: PixelValues,
    pub question: Vec<u32>,
    pub suffix: Vec<u32>,
    pub answer: Vec<u32>,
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
    /// The navigation micro-batch of `drawn` rows, read from the dataset.
    pub fn host_nav(&self, drawn: &[DrawnNav], views: usize, goal_each_step: bool) -> Result<HostNav> {
        let manifest = self.dataset.manifest();
        let cameras = manifest.cameras.len();
        if cameras != views {
            bail!(
                "dataset {} has {cameras} cameras, but `span_nav.views` = {views}",
                self.dataset.root().display()
            );
        }
        let mut batch = HostNav {
            pixels: Vec::with_capacity(drawn.len()),
            ages: Vec::with_capacity(drawn.len()),
            texts: Vec::with_capacity(drawn.len()),
            trajectories: Vec::new(),
            occupancy: None,
        };
        let (mut rows, mut samples) = (Vec::new(), Vec::new());
        for (r, d) in drawn.iter().enumerate() {
            let episode = &self.corpus.episodes[d.row.episode];
            let steps: Vec<usize> = d.history.iter().copied().chain([d.row.step]).collect();
            let mut images = Vec::new();
            for &s in &steps {
                images.extend(self.dataset.load_step_frames(&episode.steps[s])?);
            }
            if d.mirrored {
                images = images.iter().map(mirror_frame).collect();
            }
            batch.pixels.push(self.processor.preprocess(&images)?);
            batch.ages.push((0..images.len()).map(|k| d.row.step - steps[k / cameras]).collect());
            let step = &episode.steps[d.row.step];
            let goal =
                d.stop_goal.or_else(|| step_goal(goal_each_step, episode.task, episode.goal, &step.pose));
            let (instruction, goal) = if d.mirrored {
                (mirror_words(&episode.instruction), goal.map(mirror_point))
            } else {
                (episode.instruction.clone(), goal)
            };
            batch.texts.push((
                encode(self.tokenizer, &nav_prefix(&instruction))?,
                encode(self.tokenizer, &nav_suffix(goal))?,
            ));
            batch.trajectories.extend(step.trajectory.waypoints.iter().flat_map(|w| {
                let waypoint =
                    if d.stop_goal.is_some() { [0.0; 3] } else { [w.x as f32, w.y as f32, w.theta as f32] };
                if d.mirrored { mirror_waypoint(waypoint) } else { waypoint }
            }));
            if let Some(sample) = self.corpus.occupancy(d.row, self.no_occupancy) {
                rows.push(r);
                samples.push(sample);
            }
        }
        if !samples.is_empty() {
            let [z, x, y] = manifest.grid.shape_zxy();
            let mut dense = vec![0.0f32; samples.len() * z * x * y];
            self.dataset.occupancy_dense_batch(&samples, &mut dense)?;
            for (grid, &r) in dense.chunks_exact_mut(z * x * y).zip(&rows) {
                if drawn[r].mirrored {
                    mirror_dense_y(grid, y);
                }
            }
            batch.occupancy = Some((dense, rows));
        }
        Ok(batch)
    }

    /// The navigation micro-batch of `drawn` rows: read, then encoded by `model`.
    pub fn nav(&self, model: &SpanNav, drawn: &[DrawnNav], device: &Device) -> Result<NavBatch> {
        let host = self.host_nav(drawn, model.config.views, model.config.goal_each_step)?;
        let grid = self.dataset.manifest().grid.shape_zxy();
        nav_batch(model, host, grid, device)
    }

    /// The QA micro-batch of records `indices`, read from the dataset.
    pub fn host_qa(&self, indices: &[usize]) -> Result<HostQa> {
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
        self.host_qa_rows(rows)
    }

    /// The QA micro-batch of records `indices`: read, then encoded by `model`.
    pub fn qa(&self, model: &SpanNav, indices: &[usize], device: &Device) -> Result<Vec<QaInput>> {
        qa_batch(model, self.host_qa(indices)?, device)
    }

    /// QA rows of `(frames, question, answer)`: the frames patchified, the texts in the QA
    /// prompt (`qa_prompt`) as token ids.
    pub fn host_qa_rows(&self, rows: Vec<(Vec<RgbImage>, String, String)>) -> Result<HostQa> {
        let rows = rows
            .iter()
            .map(|(images, question, answer)| {
                let (question, suffix, answer) = qa_prompt(question, answer);
                Ok(HostQaRow {
                    pixels: self.processor.preprocess(images)?,
                    question: encode(self.tokenizer, &question)?,
                    suffix: encode(self.tokenizer, &suffix)?,
                    answer: encode(self.tokenizer, &answer)?,
                })
            })
            .collect::<Result<_>>()?;
        Ok(HostQa { rows })
    }

    /// QA inputs of `(frames, question, answer)` rows, the frames encoded in one vision pass.
    pub fn qa_rows(
        &self,
        model: &SpanNav,
        rows: Vec<(Vec<RgbImage>, String, String)>,
        device: &Device,
    ) -> Result<Vec<QaInput>> {
        qa_batch(model, self.host_qa_rows(rows)?, device)
    }
}

/// A navigation micro-batch on `device`: every row's frames through the vision encoder in one
/// pass, history frames pooled (in one product), labels as tensors. `grid` is the occupancy grid's `[Z, X, Y]`.
pub fn nav_batch(model: &SpanNav, host: HostNav, [z, x, y]: [usize; 3], device: &Device) -> Result<NavBatch> {
    let views = model.config.views;
    let visuals: Vec<Visual> = host.pixels.iter().map(|p| p.to_visual(device)).collect();
    let history: Vec<Vec<bool>> =
        host.ages.iter().map(|ages| ages.iter().map(|&a| a > 0).collect()).collect();
    let encoded = model.encode_pooled(&visuals.iter().collect::<Vec<_>>(), &history)?;
    let b = host.texts.len();
    let inputs = encoded
        .into_iter()
        .zip(host.ages)
        .zip(host.texts)
        .map(|((tokens, ages), (prefix, suffix))| {
            let frames = tokens
                .into_iter()
                .zip(ages)
                .enumerate()
                .map(|(k, (tokens, age))| MarkedFrame { tokens, view: k % views, age })
                .collect();
            NavInput { prefix, frames, suffix }
        })
        .collect();
    let m = model.config.waypoints;
    let trajectories = Tensor::from_data(TensorData::new(host.trajectories, [b, m, 3]), device);
    let occupancy = host.occupancy.map(|(dense, rows)| Occupancy {
        grids: Tensor::from_data(TensorData::new(dense, [rows.len(), z, x, y]), device),
        rows,
    });
    Ok(NavBatch { inputs, occupancy, trajectories })
}

/// QA inputs on `device`, every row's frames encoded in one vision pass.
pub fn qa_batch(model: &SpanNav, host: HostQa, device: &Device) -> Result<Vec<QaInput>> {
    let visuals: Vec<Visual> = host.rows.iter().map(|r| r.pixels.to_visual(device)).collect();
    let encoded = model.encode_frames(&visuals.iter().collect::<Vec<_>>())?;
    Ok(host
        .rows
        .into_iter()
        .zip(encoded)
        .map(|(row, frames)| QaInput {
            question: row.question,
            frames,
            suffix: row.suffix,
            answer: row.answer,
        })
        .collect())
}
