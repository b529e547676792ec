//! SPAN-Nav (paper §3): Qwen3-VL with history compression, the spatial token (O2H / H2O around
//! the occupancy VQ-VAE) and the spatial chain-of-thought before the action head.
//!
//! **Token order of a navigation row** (`NavInput`):
//! `[prefix text][frames: history oldest first, each step's cameras in order, then the current
//! step's cameras][suffix text][N spatial query][N spatial input][action query]`. Each frame is
//! `<|vision_start|> tokens <|vision_end|>`; a history frame's tokens are pooled `p × p`, the
//! current frame's are at full resolution. Every visual token gets its camera's learned view
//! embedding and the learned time embedding of its age in steps (0 = current). Without
//! occupancy the spatial tokens are absent; without CoT the spatial input is absent and the action
//! query cannot attend to the spatial query.
//!
//! `h_out` (the spatial query outputs) → `z_out = H2O(h_out)` → occupancy logits `Dec(z_out)`;
//! `z_in` is `Enc(O_GT)` in teacher forcing, `z_out` in student forcing and at inference, where
//! `[spatial input][action query]` run as a continuation on the prefix's KV cache. The action
//! query's output `E_act` → action head → `M × (x, y, θ)`; with `action_head.reads_latent` the
//! head also reads `z_in` itself, flattened, beside `E_act`.

use burn::module::Param;
use burn::prelude::*;
use occ_vqvae::model::{OccVqVae, VqVaeConfig};

use super::config::{SpanNavConfig, SpatialMode};
use super::history::pool_matrix;
use super::projector::{ActionHead, ActionModes, HiddenToOcc, OccToHidden, learned};
use super::sequence::{Layout, Markers, Segment, Slot};
use crate::qwen3vl::position::VisualTokens;
use crate::qwen3vl::text::{DeepStackInput, KvCache};
use crate::qwen3vl::{InputError, Qwen3Vl, Qwen3VlConfig, Visual};

/// The occupancy side: the VQ-VAE, both projectors and the learned spatial queries.
#[derive(Module, Debug)]
pub struct SpatialModules {
    pub occ: OccVqVae,
    pub o2h: OccToHidden,
    pub h2o: HiddenToOcc,
    /// `[N, hidden]`.
    pub queries: Param<Tensor<2>>,
}

#[derive(Module, Debug)]
pub struct SpanNav {
    pub vlm: Qwen3Vl,
    /// Absent when `occupancy = false`.
    pub spatial: Option<SpatialModules>,
    /// `[1, hidden]`.
    pub action_query: Param<Tensor<2>>,
    /// `[views, hidden]`, zero at initialisation (the VLM starts as it was).
    pub view_embed: Param<Tensor<2>>,
    /// `[max_age + 1, hidden]`, zero at initialisation.
    pub time_embed: Param<Tensor<2>>,
    pub action_head: ActionHead,
    #[module(skip)]
    pub config: SpanNavConfig,
    /// `[C_z, x, y]` of the occupancy latent.
    #[module(skip)]
    pub latent: [usize; 3],
}

/// One camera view's visual tokens, ready for a row.
#[derive(Debug, Clone)]
pub struct FrameTokens {
    /// `[h · w, hidden]`, row-major over the grid.
    pub embeds: Tensor<2>,
    /// One `[h · w, hidden]` per DeepStack level.
    pub deepstack: Vec<Tensor<2>>,
    /// `[h, w]` at the LLM's resolution.
    pub grid: [usize; 2],
}

impl FrameTokens {
    /// Rows `start..start + n` of these tokens (and of each DeepStack level) as a frame of `grid`.
    fn rows(&self, start: usize, n: usize, grid: [usize; 2]) -> FrameTokens {
        FrameTokens {
            embeds: self.embeds.clone().narrow(0, start, n),
            deepstack: self.deepstack.iter().map(|d| d.clone().narrow(0, start, n)).collect(),
            grid,
        }
    }
}

/// A frame placed in a navigation row.
#[derive(Debug, Clone)]
pub struct MarkedFrame {
    pub tokens: FrameTokens,
    /// Camera index (`< views`).
    pub view: usize,
    /// Steps before the current one (0 = current).
    pub age: usize,
}

/// One navigation row: its text around the frames.
#[derive(Debug, Clone)]
pub struct NavInput {
    pub prefix: Vec<u32>,
    /// In order: history frames oldest first (cameras in order within a step), then the current
    /// step's cameras.
    pub frames: Vec<MarkedFrame>,
    pub suffix: Vec<u32>,
}

/// Ground-truth occupancy of some rows of a batch.
#[derive(Debug, Clone)]
pub struct Occupancy {
    /// `[A, Z, X, Y]`, 0/1.
    pub grids: Tensor<4>,
    /// The batch row of each grid (strictly increasing).
    pub rows: Vec<usize>,
}

/// Where the action's spatial input `z_in` comes from.
#[derive(Debug, Clone)]
pub enum Forcing {
    /// `z_in = Enc(O_GT)` (quantized in the discrete variant): every row needs occupancy; one
    /// pass over the whole row.
    Teacher,
    /// `z_in = z_out` (quantized in the discrete variant): the prefix runs first, the spatial
    /// input and action query continue on its KV cache.
    Student,
    /// A given `z_in` `[B, C_z, x, y]`, used as it is; one pass.
    Latent(Box<Tensor<4>>),
}

/// What a navigation forward returns.
#[derive(Debug, Clone)]
pub struct NavOutput {
    /// `[B, M, 3]`: `(x, y, θ)` per waypoint in the robot frame (the best-scored mode's).
    pub trajectory: Tensor<3>,
    /// With `action_head.modes > 1`: every mode's plan and score.
    pub modes: Option<ActionModes>,
    /// `[B]`: with `action_head.stop`, the logit of each row's plan being a stop.
    pub stop_logits: Option<Tensor<1>>,
    /// `[B, C_z, x, y]`: `H2O(h_out)` (absent without occupancy).
    pub z_out: Option<Tensor<4>>,
    /// `[B, Z, X, Y]`: `Dec(z_out)` (of its quantization in the discrete variant).
    pub occupancy_logits: Option<Tensor<4>>,
    /// `[A, C_z, x, y]`: in teacher forcing, `Enc(O_GT)` of the annotated rows, a constant (the
    /// latent loss target, which only stage 1 scores). Other forcings leave it out, since their
    /// training loss does not use it; [`SpanNav::latent_target`] computes it for any occupancy.
    pub z_target: Option<Tensor<4>>,
    /// Discrete variant: the VQ loss of quantizing `z_out`.
    pub vq_loss: Option<Tensor<1>>,
}

/// One QA row: `[question][frames at full resolution][suffix][answer]`; the loss covers the
/// answer only (`suffix` is the chat template's text before it).
#[derive(Debug, Clone)]
pub struct QaInput {
    pub question: Vec<u32>,
    pub frames: Vec<FrameTokens>,
    pub suffix: Vec<u32>,
    pub answer: Vec<u32>,
}

/// Logits of the answer tokens: row `i` predicts `targets[i]`.
#[derive(Debug, Clone)]
pub struct QaOutput {
    /// `[answer tokens in the batch, vocab]`.
    pub logits: Tensor<2>,
    pub targets: Vec<u32>,
}

/// One row of text around full-resolution frames, `[prefix][frames][suffix]`, whose decoder
/// states are read directly (world pretraining's dense heads).
#[derive(Debug, Clone)]
pub struct FrameRow {
    pub prefix: Vec<u32>,
    pub frames: Vec<FrameTokens>,
    pub suffix: Vec<u32>,
}

/// The decoder's last hidden states over a batch of [`FrameRow`]s (left-padded).
#[derive(Debug, Clone)]
pub struct RowStates {
    /// `[B, S, hidden]`.
    pub hidden: Tensor<3>,
    /// Per row, per frame: the columns of its visual tokens, in the order of the frame's
    /// `FrameTokens::embeds` (row-major over its grid).
    pub visual_columns: Vec<Vec<Vec<usize>>>,
}

/// Which parts get no gradient.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Freeze {
    pub vision: bool,
    /// The text decoder and the LM head.
    pub llm: bool,
    pub vq_encoder: bool,
    pub vq_decoder: bool,
}

/// A batch laid out and embedded.
struct Embedded {
    layout: Layout,
    /// Rows `[zero; text tokens; visual tokens; spatial queries; action query]`, `[R, hidden]`;
    /// the spatial inputs, once known, are appended at `spatial_input_base`.
    table: Tensor<2>,
    /// `[B·S]`: the table row of each position.
    index: Vec<i64>,
    positions: [Vec<Vec<i64>>; 3],
    mask: Tensor<3>,
    /// Flattened `[B·S]` rows of the visual tokens and their DeepStack features (in that order).
    deepstack: Option<(Vec<usize>, Vec<Tensor<2>>)>,
}

impl SpanNav {
    /// A SPAN-Nav with random weights of the given VLM and VQ-VAE shapes.
    pub fn new(config: &SpanNavConfig, vlm: &Qwen3VlConfig, vqvae: &VqVaeConfig, device: &Device) -> Self {
        let hidden = vlm.text.hidden_size;
        let [x, y] = *vqvae.sizes().last().expect("the VQ-VAE has at least one level");
        let latent = [vqvae.latent_dim, x, y];
        let p = &config.projector;
        let spatial = config.occupancy.then(|| SpatialModules {
            occ: vqvae.init(device),
            o2h: OccToHidden::new(latent, config.spatial_tokens, hidden, p.shape(), device),
            h2o: HiddenToOcc::new(latent, hidden, p.shape(), device),
            queries: learned(config.spatial_tokens, hidden, device),
        });
        let zeros = |rows: usize| Param::from_tensor(Tensor::zeros([rows, hidden], device));
        let a = &config.action_head;
        let head_input = if a.reads_latent { hidden + latent.iter().product::<usize>() } else { hidden };
        Self {
            vlm: Qwen3Vl::new(vlm, device),
            spatial,
            action_query: learned(1, hidden, device),
            view_embed: zeros(config.views),
            time_embed: zeros(config.history.max_age + 1),
            action_head: ActionHead::new(
                head_input,
                a.hidden,
                a.layers,
                config.waypoints,
                a.modes,
                a.stop,
                device,
            ),
            config: config.clone(),
            latent,
        }
    }

    pub fn device(&self) -> Device {
        self.action_query.val().device()
    }

    /// The same model with the chosen parts' parameters excluded from gradients.
    pub fn freeze(mut self, freeze: Freeze) -> Self {
        if freeze.vision {
            self.vlm.model.visual = self.vlm.model.visual.no_grad();
        }
        if freeze.llm {
            self.vlm.model.language_model = self.vlm.model.language_model.no_grad();
            self.vlm.lm_head = self.vlm.lm_head.map(|h| h.no_grad());
        }
        if let Some(s) = self.spatial.as_mut() {
            if freeze.vq_encoder {
                s.occ.encoder = s.occ.encoder.clone().no_grad();
            }
            if freeze.vq_decoder {
                s.occ.decoder = s.occ.decoder.clone().no_grad();
            }
        }
        self
    }

    fn markers(&self) -> Markers {
        let c = &self.vlm.config;
        Markers {
            vision_start: c.vision_start_token_id,
            vision_end: c.vision_end_token_id,
            visual: VisualTokens {
                image_token_id: c.image_token_id,
                video_token_id: c.video_token_id,
                spatial_merge_size: c.vision.spatial_merge_size,
            },
        }
    }

    /// Encodes preprocessed images (one `[1, h, w]` grid each) in one vision pass: one
    /// `FrameTokens` per grid, visual by visual.
    pub fn encode_frames(&self, visuals: &[&Visual]) -> Result<Vec<Vec<FrameTokens>>, InputError> {
        let pooled: Vec<Vec<bool>> = visuals.iter().map(|v| vec![false; v.grids.len()]).collect();
        self.encode_pooled(visuals, &pooled)
    }

    /// [`Self::encode_frames`], with the frames marked in `pooled` (one flag per grid, visual by
    /// visual: the history frames) pooled `p × p` (`history.pool`). Frames of one grid size are
    /// pooled in one batched product.
    pub fn encode_pooled(
        &self,
        visuals: &[&Visual],
        pooled: &[Vec<bool>],
    ) -> Result<Vec<Vec<FrameTokens>>, InputError> {
        let m = self.vlm.config.vision.spatial_merge_size;
        let grids: Vec<[usize; 3]> = visuals.iter().flat_map(|v| v.grids.iter().copied()).collect();
        if let Some(g) = grids.iter().find(|g| g[0] != 1) {
            return Err(InputError::navigation(format!(
                "a navigation frame is one image: expected grid t = 1, got {g:?}"
            )));
        }
        if pooled.len() != visuals.len() || pooled.iter().zip(visuals).any(|(p, v)| p.len() != v.grids.len())
        {
            return Err(InputError::navigation("one pooling flag per frame of every visual"));
        }
        if grids.is_empty() {
            return Ok(visuals.iter().map(|_| Vec::new()).collect());
        }
        let pixels = Tensor::cat(visuals.iter().map(|v| v.pixel_values.clone()).collect(), 0);
        let out = self.vlm.model.visual.forward(pixels, &grids)?;
        let full = FrameTokens { embeds: out.embeds, deepstack: out.deepstack, grid: [0, 0] };
        // Pooled frames of one grid size, the first's when all frames share it: one product.
        let merged: Vec<[usize; 2]> = grids.iter().map(|&[_, h, w]| [h / m, w / m]).collect();
        let any_pooled = pooled.iter().flatten().any(|&p| p);
        let shared = any_pooled && merged.iter().all(|g| *g == merged[0]);
        let batch_pooled = shared.then(|| self.pool_all(&full, merged[0], merged.len()));
        let mut start = 0;
        let mut frame = 0;
        let mut frames = Vec::with_capacity(visuals.len());
        for flags in pooled {
            let mut views = Vec::with_capacity(flags.len());
            for &pool in flags {
                let grid = merged[frame];
                let n = grid[0] * grid[1];
                let own = full.rows(start, n, grid);
                views.push(match (&batch_pooled, pool) {
                    (_, false) => own,
                    (Some(all), true) => {
                        let g = all.grid[0] * all.grid[1];
                        all.rows(frame * g, g, all.grid)
                    }
                    (None, true) => self.pool(&own),
                });
                start += n;
                frame += 1;
            }
            frames.push(views);
        }
        Ok(frames)
    }

    /// `count` frames of one `grid`, their tokens consecutive in `all`, each pooled `p × p`:
    /// the pooled tokens consecutive, frame by frame.
    fn pool_all(&self, all: &FrameTokens, [h, w]: [usize; 2], count: usize) -> FrameTokens {
        let (values, grid) = pool_matrix(h, w, self.config.history.pool);
        let device = all.embeds.device();
        let g = grid[0] * grid[1];
        let matrix = Tensor::<3>::from_data(TensorData::new(values, [1, g, h * w]), &device);
        let pool = |t: &Tensor<2>| {
            let hidden = t.dims()[1];
            matrix.clone().matmul(t.clone().reshape([count, h * w, hidden])).reshape([count * g, hidden])
        };
        FrameTokens { embeds: pool(&all.embeds), deepstack: all.deepstack.iter().map(pool).collect(), grid }
    }

    /// A history frame's tokens: `p × p` average pooling of the grid (`history.pool`).
    pub fn pool(&self, frame: &FrameTokens) -> FrameTokens {
        self.pool_all(frame, frame.grid, 1)
    }

    /// The navigation rows' tails, by variant.
    fn tail(&self) -> Vec<Segment> {
        match (self.spatial.is_some(), self.config.cot) {
            (false, _) => vec![Segment::ActionQuery],
            (true, false) => vec![Segment::SpatialQuery, Segment::ActionQuery],
            (true, true) => vec![Segment::SpatialQuery, Segment::SpatialInput, Segment::ActionQuery],
        }
    }

    /// Lays out and embeds rows; frames are numbered in row order.
    fn embed(
        &self,
        rows: Vec<Vec<Segment>>,
        frames: Vec<(&FrameTokens, Option<(usize, usize)>)>,
    ) -> Result<Embedded, InputError> {
        let device = self.device();
        let hidden = self.vlm.config.text.hidden_size;
        let views = self.config.views;
        if let Some((view, _)) = frames.iter().filter_map(|f| f.1).find(|&(view, _)| view >= views) {
            return Err(InputError::navigation(format!(
                "camera {view} of a frame, but the model has {views} views"
            )));
        }
        let grids: Vec<[usize; 2]> = frames.iter().map(|f| f.0.grid).collect();
        let n = self.config.spatial_tokens;
        let markers = self.markers();
        let layout = Layout::new(&rows, &grids, n, markers);
        let positions = layout.positions(markers)?;
        let vocab = self.vlm.config.text.vocab_size;

        // Table: [zero][text][visual][spatial queries][action query], then the spatial inputs.
        let mut text_ids = Vec::new();
        let mut visual_offsets = Vec::with_capacity(frames.len());
        let mut visual_rows = 0;
        for f in &frames {
            visual_offsets.push(visual_rows);
            visual_rows += f.0.grid[0] * f.0.grid[1];
        }
        for row in &layout.slots {
            for slot in row {
                if let Slot::Text(id) = *slot {
                    if id as usize >= vocab {
                        return Err(InputError::navigation(format!(
                            "token {id} is outside the vocabulary of {vocab}"
                        )));
                    }
                    text_ids.push(i64::from(id));
                }
            }
        }
        let text_base = 1;
        let visual_base = text_base + text_ids.len();
        let query_base = visual_base + visual_rows;
        let action_base = query_base + if self.spatial.is_some() { n } else { 0 };
        let spatial_input_base = action_base + 1;
        let (s, b) = (layout.len(), layout.batch());
        let mut index = Vec::with_capacity(b * s);
        let mut text_k = 0;
        let mut visual_positions = Vec::new();
        for (r, row) in layout.slots.iter().enumerate() {
            for (c, slot) in row.iter().enumerate() {
                index.push(match *slot {
                    Slot::Pad => 0,
                    Slot::Text(_) => {
                        text_k += 1;
                        (text_base + text_k - 1) as i64
                    }
                    Slot::Visual { frame, token } => {
                        visual_positions.push(r * s + c);
                        (visual_base + visual_offsets[frame] + token) as i64
                    }
                    Slot::SpatialQuery(k) => (query_base + k) as i64,
                    Slot::ActionQuery => action_base as i64,
                    Slot::SpatialInput(k) => (spatial_input_base + r * n + k) as i64,
                });
            }
        }
        let mut parts = vec![Tensor::zeros([1, hidden], &device)];
        if !text_ids.is_empty() {
            let count = text_ids.len();
            let ids = Tensor::<2, Int>::from_data(TensorData::new(text_ids, [1, count]), &device);
            parts.push(self.vlm.model.language_model.embed(ids).reshape([count, hidden]));
        }
        if !frames.is_empty() {
            parts.push(self.marked_visual(&frames, &device));
        }
        if let Some(spatial) = &self.spatial {
            parts.push(spatial.queries.val());
        }
        parts.push(self.action_query.val());
        let table = Tensor::cat(parts, 0);
        let levels = frames.iter().map(|f| f.0.deepstack.len()).max().unwrap_or(0);
        let deepstack = (levels > 0).then(|| {
            let embeds = (0..levels)
                .map(|l| Tensor::cat(frames.iter().map(|f| f.0.deepstack[l].clone()).collect(), 0))
                .collect();
            (visual_positions, embeds)
        });
        let mask_values = layout.mask(self.spatial.is_some() && !self.config.cot);
        let mask = Tensor::<3>::from_data(TensorData::new(mask_values, [b, s, s]), &device);
        Ok(Embedded { layout, table, index, positions, mask, deepstack })
    }

    /// Visual rows of all frames with their view and time embeddings added.
    fn marked_visual(&self, frames: &[(&FrameTokens, Option<(usize, usize)>)], device: &Device) -> Tensor<2> {
        let embeds = Tensor::cat(frames.iter().map(|f| f.0.embeds.clone()).collect(), 0);
        if frames.iter().all(|f| f.1.is_none()) {
            return embeds;
        }
        let max_age = self.config.history.max_age;
        let (mut views, mut ages, mut marked) = (Vec::new(), Vec::new(), Vec::new());
        for f in frames {
            let count = f.0.grid[0] * f.0.grid[1];
            let (view, age) = f.1.unwrap_or((0, 0));
            views.extend(std::iter::repeat_n(view as i64, count));
            ages.extend(std::iter::repeat_n(age.min(max_age) as i64, count));
            marked.extend(std::iter::repeat_n(if f.1.is_some() { 1.0f32 } else { 0.0 }, count));
        }
        let rows = views.len();
        let pick = |table: Tensor<2>, idx: Vec<i64>| {
            table.select(0, Tensor::<1, Int>::from_data(TensorData::new(idx, [rows]), device))
        };
        let marks = pick(self.view_embed.val(), views) + pick(self.time_embed.val(), ages);
        let on = Tensor::<2>::from_data(TensorData::new(marked, [rows, 1]), device);
        embeds + marks * on
    }

    /// Embeddings `[B, cols, hidden]` of the columns `cols` of a layout, the spatial inputs
    /// `[B·N, hidden]` appended to the table when given.
    fn gather(
        &self,
        e: &Embedded,
        cols: std::ops::Range<usize>,
        spatial_input: Option<Tensor<2>>,
    ) -> Tensor<3> {
        let (b, s) = (e.layout.batch(), e.layout.len());
        let hidden = self.vlm.config.text.hidden_size;
        let table = match spatial_input {
            Some(rows) => Tensor::cat(vec![e.table.clone(), rows], 0),
            None => e.table.clone(),
        };
        let idx: Vec<i64> =
            (0..b).flat_map(|r| e.index[r * s + cols.start..r * s + cols.end].to_vec()).collect();
        let width = cols.len();
        table
            .select(0, Tensor::<1, Int>::from_data(TensorData::new(idx, [b * width]), &self.device()))
            .reshape([b, width, hidden])
    }

    /// Runs the decoder on columns `cols` of the layout (after the cached ones).
    fn run(
        &self,
        e: &Embedded,
        cols: std::ops::Range<usize>,
        spatial_input: Option<Tensor<2>>,
        cache: Option<&mut KvCache>,
    ) -> Tensor<3> {
        let s = e.layout.len();
        let embeds = self.gather(e, cols.clone(), spatial_input);
        let positions =
            e.positions.clone().map(|rows| rows.iter().map(|r| r[cols.clone()].to_vec()).collect());
        let mask =
            e.mask.clone().narrow(1, cols.start, cols.len()).narrow(2, 0, cols.end).unsqueeze_dim::<4>(1);
        let width = cols.len();
        let deepstack = e.deepstack.as_ref().and_then(|(positions, embeds)| {
            let inside: Vec<(usize, usize)> = positions
                .iter()
                .enumerate()
                .filter(|&(_, &p)| (cols.start..cols.end).contains(&(p % s)))
                .map(|(k, &p)| (k, (p / s) * width + p % s - cols.start))
                .collect();
            if inside.is_empty() {
                return None;
            }
            let device = self.device();
            let keep = Tensor::<1, Int>::from_data(
                TensorData::new(inside.iter().map(|&(k, _)| k as i64).collect::<Vec<_>>(), [inside.len()]),
                &device,
            );
            Some(DeepStackInput {
                positions: inside.iter().map(|&(_, p)| p).collect(),
                embeds: embeds.iter().map(|t| t.clone().select(0, keep.clone())).collect(),
            })
        });
        self.vlm.model.language_model.forward(embeds, &positions, cache, deepstack.as_ref(), Some(mask))
    }

    /// The spatial prediction from `h_out` `[B, N, hidden]`: `z_out`, the occupancy logits, the
    /// VQ loss (discrete) and the latent the action conditions on in student forcing.
    fn predict_spatial(
        &self,
        spatial: &SpatialModules,
        h_out: Tensor<3>,
    ) -> (Tensor<4>, Tensor<4>, Option<Tensor<1>>, Tensor<4>) {
        let z_out = spatial.h2o.forward(h_out);
        match self.config.spatial {
            SpatialMode::Continuous => {
                let logits = spatial.occ.decode(z_out.clone());
                (z_out.clone(), logits, None, z_out)
            }
            SpatialMode::Discrete => {
                let q = spatial.occ.quantize(z_out.clone());
                let logits = spatial.occ.decode(q.z_q.clone());
                (z_out, logits, Some(q.loss), q.z_q)
            }
        }
    }

    /// `[A, C_z, x, y]`: `Enc(O_GT)` of `occupancy`'s grids, computed without autodiff (`None`
    /// without an occupancy path). A detached encode whose graph reaches no loss would never be
    /// freed by burn (tracel-ai/burn#4970), and memory and step time would grow each step.
    pub fn latent_target(&self, occupancy: &Occupancy) -> Option<Tensor<4>> {
        let spatial = self.spatial.as_ref()?;
        Some(spatial.occ.encoder.valid().forward(occupancy.grids.clone().inner()))
    }

    /// A navigation forward over a batch of rows.
    pub fn forward(
        &self,
        inputs: &[NavInput],
        occupancy: Option<&Occupancy>,
        forcing: Forcing,
    ) -> Result<NavOutput, InputError> {
        let b = inputs.len();
        if b == 0 {
            return Err(InputError::navigation("a navigation batch needs at least one row"));
        }
        if let Some(o) = occupancy {
            let dims = o.grids.dims();
            if dims[0] != o.rows.len()
                || o.rows.windows(2).any(|w| w[0] >= w[1])
                || o.rows.iter().any(|&r| r >= b)
            {
                return Err(InputError::navigation(format!(
                    "occupancy: {} grids for rows {:?} of a batch of {b} (rows must be increasing and < {b})",
                    dims[0], o.rows
                )));
            }
        }
        let tail = self.tail();
        let mut rows = Vec::with_capacity(b);
        let mut frames = Vec::new();
        for input in inputs {
            let mut row = vec![Segment::Text(input.prefix.clone())];
            for f in &input.frames {
                row.push(Segment::Frame(frames.len()));
                frames.push((&f.tokens, Some((f.view, f.age))));
            }
            row.push(Segment::Text(input.suffix.clone()));
            row.extend(tail.iter().cloned());
            rows.push(row);
        }
        let e = self.embed(rows, frames)?;
        let s = e.layout.len();
        let hidden = self.vlm.config.text.hidden_size;
        let n = self.config.spatial_tokens;
        let action_col = s - 1;
        let Some(spatial) = &self.spatial else {
            let h = self.run(&e, 0..s, None, None);
            let action = self.action_head.forward(h.narrow(1, action_col, 1).reshape([b, hidden]), None);
            return Ok(NavOutput {
                trajectory: action.trajectory,
                modes: action.modes,
                stop_logits: action.stop_logits,
                z_out: None,
                occupancy_logits: None,
                z_target: None,
                vq_loss: None,
            });
        };
        // Teacher forcing's `Enc(O_GT)`, which the action reads (with CoT).
        let teacher = match (&forcing, self.config.cot) {
            (Forcing::Teacher, true) => {
                let Some(o) = occupancy.filter(|o| o.rows.len() == b) else {
                    return Err(InputError::navigation(
                        "teacher forcing needs ground-truth occupancy for every row",
                    ));
                };
                Some(spatial.occ.encode(o.grids.clone()))
            }
            _ => None,
        };
        // The target is a constant, for teacher forcing's `L_latent` only. With CoT it is the
        // action's `Enc(O_GT)` detached, the same values without a second encoder pass; without,
        // it is encoded without autodiff (`Self::latent_target`).
        let z_target = match (&forcing, &teacher) {
            (_, Some(z)) => Some(z.clone().detach()),
            (Forcing::Teacher, None) => occupancy.and_then(|o| self.latent_target(o)),
            _ => None,
        };
        let query_start = e.layout.columns(|s| matches!(s, Slot::SpatialQuery(_)))[0];
        if !self.config.cot {
            let h = self.run(&e, 0..s, None, None);
            let (z_out, logits, vq_loss, _) =
                self.predict_spatial(spatial, h.clone().narrow(1, query_start, n));
            let action = self.action_head.forward(h.narrow(1, action_col, 1).reshape([b, hidden]), None);
            return Ok(NavOutput {
                trajectory: action.trajectory,
                modes: action.modes,
                stop_logits: action.stop_logits,
                z_out: Some(z_out),
                occupancy_logits: Some(logits),
                z_target,
                vq_loss,
            });
        }
        let to_rows = |t: Tensor<3>| t.reshape([b * n, hidden]);
        let z_in = match forcing {
            Forcing::Student => None,
            Forcing::Latent(z) => Some(*z),
            Forcing::Teacher => {
                let z = teacher.expect("encoded above, with CoT");
                Some(match self.config.spatial {
                    SpatialMode::Continuous => z,
                    SpatialMode::Discrete => spatial.occ.quantize(z).z_q,
                })
            }
        };
        let (e_act, z_in, predicted) = match z_in {
            Some(z_in) => {
                let want = [b, self.latent[0], self.latent[1], self.latent[2]];
                if z_in.dims() != want {
                    return Err(InputError::navigation(format!(
                        "z_in: expected shape {want:?}, got {:?}",
                        z_in.dims()
                    )));
                }
                let h = self.run(&e, 0..s, Some(to_rows(spatial.o2h.forward(z_in.clone()))), None);
                let predicted = self.predict_spatial(spatial, h.clone().narrow(1, query_start, n));
                (h.narrow(1, action_col, 1), z_in, predicted)
            }
            None => {
                let prefix_end = query_start + n;
                let mut cache = KvCache::new();
                let h = self.run(&e, 0..prefix_end, None, Some(&mut cache));
                let predicted = self.predict_spatial(spatial, h.narrow(1, query_start, n));
                let z_in = predicted.3.clone();
                let rest = self.run(
                    &e,
                    prefix_end..s,
                    Some(to_rows(spatial.o2h.forward(z_in.clone()))),
                    Some(&mut cache),
                );
                (rest.narrow(1, s - 1 - prefix_end, 1), z_in, predicted)
            }
        };
        let (z_out, logits, vq_loss, _) = predicted;
        let action = self.action_head.forward(
            e_act.reshape([b, hidden]),
            self.config.action_head.reads_latent.then(|| z_in.reshape([b as i32, -1])),
        );
        Ok(NavOutput {
            trajectory: action.trajectory,
            modes: action.modes,
            stop_logits: action.stop_logits,
            z_out: Some(z_out),
            occupancy_logits: Some(logits),
            z_target,
            vq_loss,
        })
    }

    /// The decoder's last hidden states over `[prefix][frames][suffix]` rows, with the columns of
    /// each frame's visual tokens; a row's last token is column `S - 1`.
    pub fn frame_rows(&self, inputs: &[FrameRow]) -> Result<RowStates, InputError> {
        if inputs.is_empty() || inputs.iter().any(|r| r.prefix.is_empty() && r.frames.is_empty()) {
            return Err(InputError::navigation(
                "a batch of frame rows needs at least one row, each with text or frames",
            ));
        }
        let mut rows = Vec::with_capacity(inputs.len());
        let mut frames = Vec::new();
        // The frame index within its row of each frame of the batch.
        let mut index_in_row = Vec::new();
        for input in inputs {
            let mut row = vec![Segment::Text(input.prefix.clone())];
            for (k, f) in input.frames.iter().enumerate() {
                row.push(Segment::Frame(frames.len()));
                frames.push((f, None));
                index_in_row.push(k);
            }
            row.push(Segment::Text(input.suffix.clone()));
            rows.push(row);
        }
        let e = self.embed(rows, frames)?;
        let mut visual_columns: Vec<Vec<Vec<usize>>> = inputs
            .iter()
            .map(|r| r.frames.iter().map(|f| vec![0; f.grid[0] * f.grid[1]]).collect())
            .collect();
        for (r, row) in e.layout.slots.iter().enumerate() {
            for (c, slot) in row.iter().enumerate() {
                if let Slot::Visual { frame, token } = *slot {
                    visual_columns[r][index_in_row[frame]][token] = c;
                }
            }
        }
        let s = e.layout.len();
        Ok(RowStates { hidden: self.run(&e, 0..s, None, None), visual_columns })
    }

    /// The QA path: answer-token logits through the LM head.
    pub fn qa_forward(&self, inputs: &[QaInput]) -> Result<QaOutput, InputError> {
        if inputs.is_empty()
            || inputs.iter().any(|q| q.answer.is_empty() || (q.question.is_empty() && q.frames.is_empty()))
        {
            return Err(InputError::navigation(
                "a QA batch needs at least one row, each with a non-empty answer after a question or frames",
            ));
        }
        let mut rows = Vec::with_capacity(inputs.len());
        let mut frames = Vec::new();
        for q in inputs {
            let mut row = vec![Segment::Text(q.question.clone())];
            for f in &q.frames {
                row.push(Segment::Frame(frames.len()));
                frames.push((f, None));
            }
            row.push(Segment::Text(q.suffix.clone()));
            row.push(Segment::Text(q.answer.clone()));
            rows.push(row);
        }
        let e = self.embed(rows, frames)?;
        let s = e.layout.len();
        let hidden = self.vlm.config.text.hidden_size;
        let h = self.run(&e, 0..s, None, None).reshape([inputs.len() * s, hidden]);
        // The answer is the end of each row: its tokens are predicted from the positions before.
        let mut from = Vec::new();
        let mut targets = Vec::new();
        for (r, q) in inputs.iter().enumerate() {
            let start = s - q.answer.len();
            from.extend((start - 1..s - 1).map(|c| (r * s + c) as i64));
            targets.extend(&q.answer);
        }
        let count = from.len();
        let picked = h.select(0, Tensor::<1, Int>::from_data(TensorData::new(from, [count]), &self.device()));
        let logits =
            self.vlm.logits(picked.unsqueeze_dim::<3>(0)).reshape([count, self.vlm.config.text.vocab_size]);
        Ok(QaOutput { logits, targets })
    }
}
