//! One optimizer step of a stage: its micro-batches drawn and read (`StageStep::read`, no model
//! needed, so it can run ahead on another thread), then encoded, forwarded, scored and
//! backpropagated, the gradients accumulated, clipped and applied with the two learning rates
//! (`StageStep::train`); with the seconds each part took (`StepParts`).

use std::time::Instant;

use anyhow::Result;
use burn::optim::{GradientsAccumulator, GradientsParams, ModuleOptimizer};
use data::dataset::TaskKind;
use model::span_nav::SpanNav;
use serde::{Deserialize, Serialize};

use super::batch::{HostNav, HostQa, Inputs, nav_batch, qa_batch};
use super::losses::{StageKind, stage_loss};
use super::samples::{Augment, batch_rng};
use crate::clip::clip_global_norm;
use crate::config::StageRun;
use crate::param_groups::{ModuleVisit, split_off};

/// Seconds spent in each part of the steps of a run. On the CPU backends each operation runs
/// when it is called, so each timer measures its part; on wgpu, work queued in one part may run
/// in a later one.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StepParts {
    /// Reading rows: frames decoded and patchified, prompts tokenised, labels read. The trainer
    /// does this on its prefetch thread (`super::prefetch`), beside the other parts.
    pub data: f64,
    /// The trainer waiting for a prefetched step.
    pub wait: f64,
    /// The vision encoder and history pooling (forward).
    pub vision: f64,
    /// The rest of the forward: the LLM, the projectors, the VQ-VAE and the action head.
    pub forward: f64,
    /// The loss terms and their host copies.
    pub loss: f64,
    pub backward: f64,
    /// Accumulating, clipping and AdamW.
    pub optimizer: f64,
}

impl StepParts {
    /// The seconds on the training thread: every part but `data`.
    pub fn trainer(&self) -> f64 {
        self.wait + self.vision + self.forward + self.loss + self.backward + self.optimizer
    }
}

/// Seconds since `start`, added to `part`.
fn lap(part: &mut f64, start: &mut Instant) {
    let now = Instant::now();
    *part += (now - *start).as_secs_f64();
    *start = now;
}

/// One micro-batch as read from the dataset.
#[derive(Debug, Clone, PartialEq)]
pub struct HostMicro {
    pub nav: HostNav,
    pub qa: Option<HostQa>,
}

impl HostMicro {
    /// Navigation plus QA rows.
    pub fn rows(&self) -> u64 {
        (self.nav.texts.len() + self.qa.as_ref().map_or(0, |q| q.rows.len())) as u64
    }
}

/// What a step reports.
#[derive(Debug, Clone)]
pub enum Stepped {
    /// The model after the update, each micro-batch's `(term, value)` list (with `loss` first)
    /// and the gradients' global norm before clipping.
    Done { model: Box<SpanNav>, terms: Vec<Vec<(&'static str, f64)>>, grad_norm: f64 },
    /// A loss term was not finite: nothing was applied.
    NonFinite { term: &'static str, value: f64 },
}

/// The parameters trained at `head_lr`.
fn head_modules(model: &SpanNav) -> Vec<&dyn ModuleVisit> {
    let mut parts: Vec<&dyn ModuleVisit> =
        vec![&model.action_query, &model.view_embed, &model.time_embed, &model.action_head];
    if let Some(s) = &model.spatial {
        parts.extend([&s.o2h as &dyn ModuleVisit, &s.h2o, &s.queries]);
    }
    parts
}

/// Splits `grads` into (backbone, heads).
fn split_heads(model: &SpanNav, grads: GradientsParams) -> (GradientsParams, GradientsParams) {
    split_off(&head_modules(model), grads)
}

/// How a stage's steps are made.
pub struct StageStep<'a> {
    pub inputs: Inputs<'a>,
    pub stage: StageKind,
    pub run: &'a StageRun,
    /// The tasks drawn and their weights (`Corpus::weighted_tasks`).
    pub tasks: Vec<(TaskKind, f64)>,
    pub span_nav: &'a model::span_nav::SpanNavConfig,
    pub seed: u64,
}

impl StageStep<'_> {
    /// Reads the micro-batches of optimizer step `step` (a pure function of the seed and the
    /// step).
    pub fn read(&self, step: u64) -> Result<Vec<HostMicro>> {
        (0..self.run.grad_accum)
            .map(|micro| {
                let mut rng = batch_rng(self.seed, step, micro);
                let corpus = self.inputs.corpus;
                let drawn = corpus.draw_nav(
                    &self.tasks,
                    &self.span_nav.history,
                    self.run.batch_size,
                    &Augment {
                        mirror: self.run.mirror,
                        stop_goal_redraw: self.run.stop_goal_redraw,
                        stop_radius: self.span_nav.action_head.stop_radius,
                    },
                    &mut rng,
                );
                let qa_rows = corpus.draw_qa(self.run.qa_batch_size, &mut rng);
                let nav = self.inputs.host_nav(&drawn, self.span_nav.views, self.span_nav.goal_each_step)?;
                let qa = if qa_rows.is_empty() { None } else { Some(self.inputs.host_qa(&qa_rows)?) };
                Ok(HostMicro { nav, qa })
            })
            .collect()
    }

    /// Trains one step on `micros` (from [`Self::read`]) at backbone learning rate `lr`.
    pub fn train(
        &self,
        model: SpanNav,
        optimizer: &mut ModuleOptimizer,
        micros: Vec<HostMicro>,
        lr: f64,
        parts: &mut StepParts,
    ) -> Result<Stepped> {
        let device = model.device();
        let grid = self.inputs.dataset.manifest().grid.shape_zxy();
        let accum = micros.len();
        let mut accumulator = GradientsAccumulator::<SpanNav>::new();
        let mut terms = Vec::with_capacity(accum);
        let mut clock = Instant::now();
        for micro in micros {
            let nav = nav_batch(&model, micro.nav, grid, &device)?;
            lap(&mut parts.vision, &mut clock);
            let out = model.forward(&nav.inputs, nav.occupancy.as_ref(), self.stage.forcing())?;
            lap(&mut parts.forward, &mut clock);
            let qa = match micro.qa {
                Some(q) => {
                    let inputs = qa_batch(&model, q, &device)?;
                    lap(&mut parts.vision, &mut clock);
                    let out = model.qa_forward(&inputs)?;
                    lap(&mut parts.forward, &mut clock);
                    Some(out)
                }
                None => None,
            };
            let losses = stage_loss(
                self.stage,
                &self.run.loss,
                &out,
                nav.occupancy.as_ref(),
                &nav.trajectories,
                model.config.action_head.stop_radius,
                qa.as_ref(),
            );
            let mut host: Vec<(&'static str, f64)> = Vec::with_capacity(losses.terms.len() + 1);
            host.push(("loss", f64::from(losses.total.clone().into_scalar::<f32>())));
            for (n, t) in &losses.terms {
                host.push((n, f64::from(t.clone().into_scalar::<f32>())));
            }
            lap(&mut parts.loss, &mut clock);
            if let Some(&(term, value)) = host.iter().find(|(_, v)| !v.is_finite()) {
                return Ok(Stepped::NonFinite { term, value });
            }
            terms.push(host);
            let grads = losses.total.div_scalar(accum as f64).backward();
            lap(&mut parts.backward, &mut clock);
            accumulator.accumulate(&model, GradientsParams::from_grads(grads, &model));
            lap(&mut parts.optimizer, &mut clock);
        }
        let mut grads = accumulator.grads();
        let grad_norm = clip_global_norm(&model, &mut grads, self.run.optim.grad_clip);
        let (backbone, heads) = split_heads(&model, grads);
        let model = optimizer.step(lr, model, backbone);
        let model = optimizer.step(lr * self.run.head_lr / self.run.optim.lr, model, heads);
        lap(&mut parts.optimizer, &mut clock);
        Ok(Stepped::Done { model: Box::new(model), terms, grad_norm })
    }
}
