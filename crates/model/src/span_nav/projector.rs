//! The projectors between the occupancy latent map and the LLM's hidden space (paper §3.2), and
//! the action head (§3.3).
//!
//! Both projectors are one multi-head cross-attention so that any token count `N` works with any
//! latent grid. In that attention each spatial token is `S` *parts* of `width` (`projector.parts`):
//! **Proj_O2H** lets `N · S` learned queries attend over the `x · y` latent cells (each `C_z`
//! wide, projected to `width` and given a learned position) and maps each token's `S` parts,
//! concatenated, to its hidden state; **Proj_H2O** projects each hidden state to `S` parts, lets
//! `x · y` learned cell queries attend over the `N · S` parts, refines each cell with an MLP, and
//! maps it back to `C_z`.
//!
//! The parts are what let one token carry a map. With `S = 1` and `N = 1`, H2O's attention has a
//! single key, so its softmax is 1 for every cell and every cell reads the same vector (only the
//! MLP on its learned query tells cells apart), and O2H pools the whole map into `heads` weighted
//! means. With `S` parts, each cell reads its own mixture of the token's parts and O2H's queries
//! pick out `N · S` parts of the map.

use burn::module::Param;
use burn::nn::Linear;
use burn::prelude::*;
use burn::tensor::Distribution;

use crate::gelu::gelu;
use crate::qwen3vl::layers::{LayerNorm, attention, linear};

/// Learned vectors `[rows, width]`, normal with σ = 0.02.
pub(crate) fn learned(rows: usize, width: usize, device: &Device) -> Param<Tensor<2>> {
    Param::from_tensor(Tensor::random([rows, width], Distribution::Normal(0.0, 0.02), device))
}

/// The projectors' attention: its `width`, `heads`, and the `parts` each spatial token is split
/// into (see the module's doc).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ProjectorShape {
    pub width: usize,
    pub heads: usize,
    pub parts: usize,
}

/// Multi-head attention of queries `[B, Sq, width]` over keys/values `[B, Sk, width]`.
#[derive(Module, Debug)]
pub struct CrossAttention {
    pub q_proj: Linear,
    pub k_proj: Linear,
    pub v_proj: Linear,
    pub o_proj: Linear,
    #[module(skip)]
    heads: usize,
}

impl CrossAttention {
    pub fn new(width: usize, heads: usize, device: &Device) -> Self {
        Self {
            q_proj: linear(width, width, true, device),
            k_proj: linear(width, width, true, device),
            v_proj: linear(width, width, true, device),
            o_proj: linear(width, width, true, device),
            heads,
        }
    }

    pub fn forward(&self, queries: Tensor<3>, context: Tensor<3>) -> Tensor<3> {
        let [b, sq, width] = queries.dims();
        let sk = context.dims()[1];
        let d = width / self.heads;
        let split = |t: Tensor<3>, s: usize| t.reshape([b, s, self.heads, d]).swap_dims(1, 2);
        let q = split(self.q_proj.forward(queries), sq);
        let k = split(self.k_proj.forward(context.clone()), sk);
        let v = split(self.v_proj.forward(context), sk);
        let out = attention(q, k, v, None, (d as f64).powf(-0.5));
        self.o_proj.forward(out.swap_dims(1, 2).reshape([b, sq, width]))
    }
}

/// `z [B, C_z, x, y]` → `N` spatial tokens `[B, N, hidden]`.
#[derive(Module, Debug)]
pub struct OccToHidden {
    pub cell_proj: Linear,
    pub cell_pos: Param<Tensor<2>>,
    pub norm: LayerNorm,
    pub queries: Param<Tensor<2>>,
    pub attn: CrossAttention,
    pub out_norm: LayerNorm,
    pub out_fc1: Linear,
    pub out_fc2: Linear,
    /// `S`.
    #[module(skip)]
    parts: usize,
}

/// `N` hidden states `[B, N, hidden]` → latent map `[B, C_z, x, y]`.
#[derive(Module, Debug)]
pub struct HiddenToOcc {
    pub in_proj: Linear,
    pub norm: LayerNorm,
    pub cell_queries: Param<Tensor<2>>,
    pub attn: CrossAttention,
    pub mlp_norm: LayerNorm,
    pub mlp_fc1: Linear,
    pub mlp_fc2: Linear,
    pub out_proj: Linear,
    /// `[C_z, x, y]`.
    #[module(skip)]
    latent: [usize; 3],
    /// `S`.
    #[module(skip)]
    parts: usize,
}

/// The latent map as a cell sequence: `[B, C, x, y]` → `[B, x·y, C]`.
fn cells(z: Tensor<4>) -> Tensor<3> {
    let [b, c, x, y] = z.dims();
    z.permute([0, 2, 3, 1]).reshape([b, x * y, c])
}

impl OccToHidden {
    /// For a latent `[C_z, x, y]` and `tokens` spatial tokens of width `hidden`, each `parts`
    /// attention queries of `width`.
    pub fn new(
        latent: [usize; 3],
        tokens: usize,
        hidden: usize,
        shape: ProjectorShape,
        device: &Device,
    ) -> Self {
        let [c, x, y] = latent;
        let ProjectorShape { width, heads, parts } = shape;
        Self {
            cell_proj: linear(c, width, true, device),
            cell_pos: learned(x * y, width, device),
            norm: LayerNorm::new(width, 1e-6, device),
            queries: learned(tokens * parts, width, device),
            attn: CrossAttention::new(width, heads, device),
            out_norm: LayerNorm::new(width, 1e-6, device),
            out_fc1: linear(parts * width, hidden, true, device),
            out_fc2: linear(hidden, hidden, true, device),
            parts,
        }
    }

    pub fn forward(&self, z: Tensor<4>) -> Tensor<3> {
        let b = z.dims()[0];
        let context =
            self.norm.forward(self.cell_proj.forward(cells(z)) + self.cell_pos.val().unsqueeze_dim(0));
        let [queries, width] = self.queries.dims();
        let q = self.queries.val().unsqueeze_dim::<3>(0).expand([b, queries, width]);
        let x = q.clone() + self.attn.forward(q, context);
        let tokens = self.out_norm.forward(x).reshape([b, queries / self.parts, self.parts * width]);
        self.out_fc2.forward(gelu(self.out_fc1.forward(tokens)))
    }
}

impl HiddenToOcc {
    pub fn new(latent: [usize; 3], hidden: usize, shape: ProjectorShape, device: &Device) -> Self {
        let [c, x, y] = latent;
        let ProjectorShape { width, heads, parts } = shape;
        Self {
            in_proj: linear(hidden, parts * width, true, device),
            norm: LayerNorm::new(width, 1e-6, device),
            cell_queries: learned(x * y, width, device),
            attn: CrossAttention::new(width, heads, device),
            mlp_norm: LayerNorm::new(width, 1e-6, device),
            mlp_fc1: linear(width, 2 * width, true, device),
            mlp_fc2: linear(2 * width, width, true, device),
            out_proj: linear(width, c, true, device),
            latent,
            parts,
        }
    }

    pub fn forward(&self, hidden: Tensor<3>) -> Tensor<4> {
        let [b, n, _] = hidden.dims();
        let [c, x, y] = self.latent;
        let [cells, width] = self.cell_queries.dims();
        let context = self.norm.forward(self.in_proj.forward(hidden).reshape([b, n * self.parts, width]));
        let queries = self.cell_queries.val().unsqueeze_dim::<3>(0).expand([b, cells, width]);
        let h = queries.clone() + self.attn.forward(queries, context);
        let h = h.clone() + self.mlp_fc2.forward(gelu(self.mlp_fc1.forward(self.mlp_norm.forward(h))));
        self.out_proj.forward(h).reshape([b, x, y, c]).permute([0, 3, 1, 2])
    }
}

/// The action head: `E_act [B, hidden]`, beside it the latent `z_in` `[B, C_z · x · y]` when it
/// reads it, → trajectory `[B, M, 3]` through `layers` linear layers with GELU between them.
///
/// With `modes = K > 1` (not in the paper; `docs/span-nav.md`) the last layer gives `K` trajectories
/// and a score for each, and the plan is the best-scored one: a multiple-trajectory head (Cui et
/// al. 2019) whose modes can each keep one way around an obstacle, where a single L2-regressed
/// plan is the mean of left and right.
#[derive(Module, Debug)]
pub struct ActionHead {
    pub layers: Vec<Linear>,
    /// With a stop output: the linear from the last layer's input to the stop logit.
    pub stop: Option<Linear>,
    #[module(skip)]
    waypoints: usize,
    #[module(skip)]
    modes: usize,
}

/// What the action head predicts.
#[derive(Debug, Clone)]
pub struct ActionOutput {
    /// `[B, M, 3]`: the plan, `(x, y, θ)` per waypoint (with several modes, the best-scored one's).
    pub trajectory: Tensor<3>,
    /// With `K > 1` modes: every mode's plan and score.
    pub modes: Option<ActionModes>,
    /// `[B]`: with a stop output, the logit of the plan being a stop.
    pub stop_logits: Option<Tensor<1>>,
}

/// A multiple-trajectory head's modes.
#[derive(Debug, Clone)]
pub struct ActionModes {
    /// `[B, K, M, 3]`: each mode's plan.
    pub trajectories: Tensor<4>,
    /// `[B, K]`: each mode's score, the unnormalised log-probability that it is the one to follow.
    pub logits: Tensor<2>,
}

impl ActionModes {
    /// `[B, M, 3]`: the plan of each row's best-scored mode (on flex, the first of equal scores).
    pub fn best(&self) -> Tensor<3> {
        let [b, _, m, _] = self.trajectories.dims();
        let index = self.logits.clone().argmax(1).reshape([b, 1, 1, 1]).expand([b, 1, m, 3]);
        self.trajectories.clone().gather(1, index).reshape([b, m, 3])
    }
}

impl ActionHead {
    /// `input`: the width of what it reads (`hidden`, or `hidden + C_z · x · y` with the latent);
    /// `modes`: the trajectories it predicts (≥ 1); `stop`: whether it gives a stop logit too.
    pub fn new(
        input: usize,
        width: usize,
        layers: usize,
        waypoints: usize,
        modes: usize,
        stop: bool,
        device: &Device,
    ) -> Self {
        let out = if modes == 1 { waypoints * 3 } else { modes * (waypoints * 3 + 1) };
        let sizes: Vec<usize> =
            std::iter::once(input).chain(std::iter::repeat_n(width, layers - 1)).chain([out]).collect();
        let last_input = sizes[sizes.len() - 2];
        Self {
            layers: sizes.windows(2).map(|w| linear(w[0], w[1], true, device)).collect(),
            stop: stop.then(|| linear(last_input, 1, true, device)),
            waypoints,
            modes,
        }
    }

    /// `e_act [B, hidden]`, `latent [B, C_z · x · y]` (for a head that reads it).
    pub fn forward(&self, e_act: Tensor<2>, latent: Option<Tensor<2>>) -> ActionOutput {
        let b = e_act.dims()[0];
        let last = self.layers.len() - 1;
        let mut x = match latent {
            Some(z) => Tensor::cat(vec![e_act, z], 1),
            None => e_act,
        };
        for layer in &self.layers[..last] {
            x = gelu(layer.forward(x));
        }
        let stop_logits = self.stop.as_ref().map(|s| s.forward(x.clone()).reshape([b]));
        let x = self.layers[last].forward(x);
        let (k, m) = (self.modes, self.waypoints);
        if k == 1 {
            return ActionOutput { trajectory: x.reshape([b, m, 3]), modes: None, stop_logits };
        }
        let modes = ActionModes {
            trajectories: x.clone().narrow(1, 0, k * m * 3).reshape([b, k, m, 3]),
            logits: x.narrow(1, k * m * 3, k),
        };
        ActionOutput { trajectory: modes.best(), modes: Some(modes), stop_logits }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::qwen3vl::layers::to_host;

    #[test]
    fn shapes_hold_for_every_token_count() {
        let device = Device::flex();
        let latent = [4, 6, 5];
        let z = Tensor::<4>::random([2, 4, 6, 5], Distribution::Normal(0.0, 1.0), &device);
        for (n, parts) in [(1, 1), (1, 8), (4, 3), (16, 1), (150, 2)] {
            let shape = ProjectorShape { width: 16, heads: 2, parts };
            let h = OccToHidden::new(latent, n, 24, shape, &device).forward(z.clone());
            assert_eq!(h.dims(), [2, n, 24]);
            let back = HiddenToOcc::new(latent, 24, shape, &device).forward(h);
            assert_eq!(back.dims(), [2, 4, 6, 5]);
        }
        let t =
            ActionHead::new(24, 32, 3, 8, 1, false, &device).forward(Tensor::zeros([2, 24], &device), None);
        assert_eq!(t.trajectory.dims(), [2, 8, 3]);
        assert!(t.modes.is_none() && t.stop_logits.is_none());
        for layers in [1, 3] {
            let t = ActionHead::new(24, 32, layers, 8, 1, true, &device)
                .forward(Tensor::zeros([2, 24], &device), None);
            assert_eq!(t.stop_logits.expect("a stop output").dims(), [2]);
        }
        let t =
            ActionHead::new(24, 32, 3, 8, 3, false, &device).forward(Tensor::zeros([2, 24], &device), None);
        let modes = t.modes.expect("three modes");
        assert_eq!(
            (t.trajectory.dims(), modes.trajectories.dims(), modes.logits.dims()),
            ([2, 8, 3], [2, 3, 8, 3], [2, 3])
        );
    }

    #[test]
    fn the_plan_is_the_best_scored_mode() {
        let device = Device::flex();
        // [B = 2, K = 3, M = 1, 3]: mode k of row r is (10 r + k, 0, 0).
        let values: Vec<f32> =
            (0..2).flat_map(|r| (0..3).flat_map(move |k| [(10 * r + k) as f32, 0.0, 0.0])).collect();
        let modes = ActionModes {
            trajectories: Tensor::<4>::from_data(TensorData::new(values, [2, 3, 1, 3]), &device),
            logits: Tensor::<2>::from_floats([[0.0, 2.0, 1.0], [5.0, -1.0, 5.0]], &device),
        };
        // Row 0 takes mode 1; row 1's tie between modes 0 and 2 goes to the first.
        assert_eq!(to_host(modes.best()), [1.0, 0.0, 0.0, 10.0, 0.0, 0.0]);
    }

    /// O2H then H2O as an autoencoder through one token.
    #[derive(Module, Debug)]
    struct ThroughOneToken {
        o2h: OccToHidden,
        h2o: HiddenToOcc,
    }

    /// The mean squared error, over the maps' variance, of `maps` `[B, C_z, x, y]` sent through
    /// one token of width `hidden` with `parts` attention parts, after `steps` AdamW steps on them.
    fn relative_error_through_one_token(maps: &Tensor<4>, hidden: usize, parts: usize, steps: usize) -> f32 {
        use burn::optim::{AdamWConfig, GradientsParams};
        let device = maps.device();
        let [_, c, x, y] = maps.dims();
        let shape = ProjectorShape { width: 16, heads: 2, parts };
        let mut net = ThroughOneToken {
            o2h: OccToHidden::new([c, x, y], 1, hidden, shape, &device),
            h2o: HiddenToOcc::new([c, x, y], hidden, shape, &device),
        };
        let mut optimizer = AdamWConfig::new().with_weight_decay(0.0).init();
        let error = |net: &ThroughOneToken| {
            (net.h2o.forward(net.o2h.forward(maps.clone())) - maps.clone()).powi_scalar(2).mean()
        };
        for _ in 0..steps {
            let grads = GradientsParams::from_grads(error(&net).backward(), &net);
            net = optimizer.step(3e-3, net, grads);
        }
        let mean = maps.clone().mean().into_scalar::<f32>();
        let variance = maps.clone().sub_scalar(mean).powi_scalar(2).mean();
        (error(&net) / variance).into_scalar::<f32>()
    }

    #[test]
    fn one_token_carries_a_map_only_through_several_parts() {
        let device = Device::flex().autodiff();
        device.seed(3);
        let maps = Tensor::<4>::random([8, 4, 6, 5], Distribution::Normal(0.0, 1.0), &device);
        let one = relative_error_through_one_token(&maps, 24, 1, 300);
        let eight = relative_error_through_one_token(&maps, 24, 8, 300);
        assert!(eight < 0.5 * one, "one part {one}, eight parts {eight}");
    }

    #[test]
    fn cells_follow_the_grid_in_row_major_order() {
        let device = Device::flex();
        // [1, C=2, x=2, y=2]: cell (i, j) = (z[0, 0, i, j], z[0, 1, i, j]).
        let z = Tensor::<4>::from_floats([[[[0.0, 1.0], [2.0, 3.0]], [[10.0, 11.0], [12.0, 13.0]]]], &device);
        assert_eq!(to_host(cells(z)), vec![0.0, 10.0, 1.0, 11.0, 2.0, 12.0, 3.0, 13.0]);
    }
}
