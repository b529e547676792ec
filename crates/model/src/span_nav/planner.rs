//! The inference API for evaluation and deployment: a planner session takes the prompt's prefix
//! (the instruction) once and then one observation (all cameras) and the prompt's suffix (the
//! step's goal, `prompt::step_suffix`) per step, keeps its own history, and returns each
//! step's trajectory and predicted occupancy.
//!
//! Each step's views go through the vision encoder once: the current step's tokens are used at
//! full resolution, and when the next step arrives they are pooled and kept as history. The
//! history frames of a step are drawn by `history::sample_history` with a seed derived from the
//! session seed and the step number, so a replayed episode plans identically.

use burn::prelude::*;
use data::occupancy::OccupancyError;
use data::rng::Rng;
use data::{GridSpec, OccupancyGrid};

use super::history::sample_history;
use super::model::{Forcing, FrameTokens, MarkedFrame, NavInput, SpanNav};
use image::RgbImage;

use crate::qwen3vl::layers::to_host;
use crate::qwen3vl::{ImageProcessor, InputError, Visual};

/// One step's plan.
#[derive(Debug, Clone)]
pub struct Plan {
    /// `M` waypoints `(x, y, θ)` in the robot frame at this step (metres, radians).
    pub trajectory: Vec<[f32; 3]>,
    /// `[Z, X, Y]` occupancy logits of this step (absent without occupancy).
    pub occupancy_logits: Option<Tensor<3>>,
    /// With `action_head.stop`: the probability that this step's plan is a stop.
    pub stop_probability: Option<f32>,
}

impl Plan {
    /// The plan's own stop decision, with a stop output: its probability above one half.
    pub fn stops(&self) -> Option<bool> {
        self.stop_probability.map(|p| p > 0.5)
    }

    /// The predicted occupancy on `grid` (the decoder's grid; a voxel is occupied where its logit
    /// is positive); `None` for a model without occupancy.
    pub fn occupancy(&self, grid: GridSpec) -> Option<Result<OccupancyGrid, OccupancyError>> {
        let logits = self.occupancy_logits.clone()?;
        Some(OccupancyGrid::from_dense(grid, &to_host(logits.greater_elem(0.0).float())))
    }
}

pub struct PlannerSession<'m> {
    model: &'m SpanNav,
    prefix: Vec<u32>,
    seed: u64,
    /// Pooled tokens of every past step, one entry per camera.
    history: Vec<Vec<FrameTokens>>,
    /// Full-resolution tokens of the last step, pooled when the next one arrives.
    last: Option<Vec<FrameTokens>>,
}

impl<'m> PlannerSession<'m> {
    /// A session for one episode: `prefix` holds the token ids of the prompt before the frames
    /// (the instruction is in it).
    pub fn new(model: &'m SpanNav, prefix: Vec<u32>, seed: u64) -> Self {
        Self { model, prefix, seed, history: Vec::new(), last: None }
    }

    /// Steps taken so far.
    pub fn steps(&self) -> usize {
        self.history.len() + usize::from(self.last.is_some())
    }

    /// Plans from this step's camera frames (one per camera, in camera order), preprocessed by
    /// `processor` (`span_nav::image_processor`, as in training); `suffix` as in [`Self::step`].
    pub fn step_images(
        &mut self,
        frames: &[RgbImage],
        suffix: &[u32],
        processor: &ImageProcessor,
    ) -> Result<Plan, InputError> {
        let views = processor.preprocess(frames)?.to_visual(&self.model.device());
        self.step(&views, suffix)
    }

    /// Plans from this step's views: `views` holds one preprocessed image per camera, in camera
    /// order (`grids.len()` = the model's `views`); `suffix` the token ids of the prompt after the
    /// frames at this step.
    pub fn step(&mut self, views: &Visual, suffix: &[u32]) -> Result<Plan, InputError> {
        let cameras = self.model.config.views;
        if views.grids.len() != cameras {
            return Err(InputError::navigation(format!(
                "a step needs one image per camera: expected {cameras}, got {}",
                views.grids.len()
            )));
        }
        let current = self.model.encode_frames(&[views])?.remove(0);
        if let Some(last) = self.last.take() {
            self.history.push(last.iter().map(|f| self.model.pool(f)).collect());
        }
        let h = &self.model.config.history;
        let step = self.history.len();
        let seed = Rng::new(self.seed).fork(step as u64).next_u64();
        let mut frames = Vec::new();
        for i in sample_history(step, h.frames, h.decay, h.floor, seed) {
            for (view, tokens) in self.history[i].iter().enumerate() {
                frames.push(MarkedFrame { tokens: tokens.clone(), view, age: step - i });
            }
        }
        for (view, tokens) in current.iter().enumerate() {
            frames.push(MarkedFrame { tokens: tokens.clone(), view, age: 0 });
        }
        let input = NavInput { prefix: self.prefix.clone(), frames, suffix: suffix.to_vec() };
        let out = self.model.forward(&[input], None, Forcing::Student)?;
        self.last = Some(current);
        let m = self.model.config.waypoints;
        let values = to_host(out.trajectory);
        Ok(Plan {
            trajectory: (0..m).map(|k| [values[3 * k], values[3 * k + 1], values[3 * k + 2]]).collect(),
            occupancy_logits: out.occupancy_logits.map(|l| l.squeeze_dim::<3>(0)),
            stop_probability: out.stop_logits.map(|l| 1.0 / (1.0 + (-to_host(l)[0]).exp())),
        })
    }
}
