//! The projectors between the occupancy latent map and the LLM's hidden space (paper §3.2), and
//! the action head (§3.3).
//!
//! Both projectors are one multi-head cross-attention so that any token count `N` works with any
//! latent grid: **Proj_O2H** lets `N` learned queries attend over the `x · y` latent cells (each
//! `C_z` wide, projected to `width` and given a learned position) and maps the result to `N`
//! hidden states; **Proj_H2O** lets `x · y` learned cell queries attend over the `N` hidden
//! states, refines each cell with an MLP, and maps it back to `C_z`. With `N = 1` O2H is attention
//! pooling of the map into one token and H2O decodes every cell from that token and the cell's
//! own position.

use burn::module::Param;
use burn::nn::Linear;
use burn::prelude::*;
use burn::tensor::Distribution;
use burn::tensor::activation::gelu;

use crate::qwen3vl::layers::{LayerNorm, attention, linear};

/// Learned vectors `[rows, width]`, normal with σ = 0.02.
pub(crate) fn learned(rows: usize, width: usize, device: &Device) -> Param<Tensor<2>> {
    Param::from_tensor(Tensor::random([rows, width], Distribution::Normal(0.0, 0.02), device))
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
}

/// The latent map as a cell sequence: `[B, C, x, y]` → `[B, x·y, C]`.
fn cells(z: Tensor<4>) -> Tensor<3> {
    let [b, c, x, y] = z.dims();
    z.permute([0, 2, 3, 1]).reshape([b, x * y, c])
}

impl OccToHidden {
    /// For a latent `[C_z, x, y]` and `tokens` spatial tokens of width `hidden`.
    pub fn new(
        latent: [usize; 3],
        tokens: usize,
        hidden: usize,
        width: usize,
        heads: usize,
        device: &Device,
    ) -> Self {
        let [c, x, y] = latent;
        Self {
            cell_proj: linear(c, width, true, device),
            cell_pos: learned(x * y, width, device),
            norm: LayerNorm::new(width, 1e-6, device),
            queries: learned(tokens, width, device),
            attn: CrossAttention::new(width, heads, device),
            out_norm: LayerNorm::new(width, 1e-6, device),
            out_fc1: linear(width, hidden, true, device),
            out_fc2: linear(hidden, hidden, true, device),
        }
    }

    pub fn forward(&self, z: Tensor<4>) -> Tensor<3> {
        let b = z.dims()[0];
        let context =
            self.norm.forward(self.cell_proj.forward(cells(z)) + self.cell_pos.val().unsqueeze_dim(0));
        let [n, width] = self.queries.dims();
        let queries = self.queries.val().unsqueeze_dim::<3>(0).expand([b, n, width]);
        let x = queries.clone() + self.attn.forward(queries, context);
        self.out_fc2.forward(gelu(self.out_fc1.forward(self.out_norm.forward(x))))
    }
}

impl HiddenToOcc {
    pub fn new(latent: [usize; 3], hidden: usize, width: usize, heads: usize, device: &Device) -> Self {
        let [c, x, y] = latent;
        Self {
            in_proj: linear(hidden, width, true, device),
            norm: LayerNorm::new(width, 1e-6, device),
            cell_queries: learned(x * y, width, device),
            attn: CrossAttention::new(width, heads, device),
            mlp_norm: LayerNorm::new(width, 1e-6, device),
            mlp_fc1: linear(width, 2 * width, true, device),
            mlp_fc2: linear(2 * width, width, true, device),
            out_proj: linear(width, c, true, device),
            latent,
        }
    }

    pub fn forward(&self, hidden: Tensor<3>) -> Tensor<4> {
        let b = hidden.dims()[0];
        let [c, x, y] = self.latent;
        let context = self.norm.forward(self.in_proj.forward(hidden));
        let [cells, width] = self.cell_queries.dims();
        let queries = self.cell_queries.val().unsqueeze_dim::<3>(0).expand([b, cells, width]);
        let h = queries.clone() + self.attn.forward(queries, context);
        let h = h.clone() + self.mlp_fc2.forward(gelu(self.mlp_fc1.forward(self.mlp_norm.forward(h))));
        self.out_proj.forward(h).reshape([b, x, y, c]).permute([0, 3, 1, 2])
    }
}

/// The action head: `E_act [B, hidden]` → trajectory `[B, M, 3]` through `layers` linear layers
/// with GELU between them.
#[derive(Module, Debug)]
pub struct ActionHead {
    pub layers: Vec<Linear>,
    #[module(skip)]
    waypoints: usize,
}

impl ActionHead {
    pub fn new(hidden: usize, width: usize, layers: usize, waypoints: usize, device: &Device) -> Self {
        let sizes: Vec<usize> = std::iter::once(hidden)
            .chain(std::iter::repeat_n(width, layers - 1))
            .chain([waypoints * 3])
            .collect();
        Self { layers: sizes.windows(2).map(|w| linear(w[0], w[1], true, device)).collect(), waypoints }
    }

    pub fn forward(&self, e_act: Tensor<2>) -> Tensor<3> {
        let b = e_act.dims()[0];
        let last = self.layers.len() - 1;
        let mut x = e_act;
        for (i, layer) in self.layers.iter().enumerate() {
            x = layer.forward(x);
            if i < last {
                x = gelu(x);
            }
        }
        x.reshape([b, self.waypoints, 3])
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
        for n in [1, 4, 16, 150] {
            let h = OccToHidden::new(latent, n, 24, 16, 2, &device).forward(z.clone());
            assert_eq!(h.dims(), [2, n, 24]);
            let back = HiddenToOcc::new(latent, 24, 16, 2, &device).forward(h);
            assert_eq!(back.dims(), [2, 4, 6, 5]);
        }
        let t = ActionHead::new(24, 32, 3, 8, &device).forward(Tensor::zeros([2, 24], &device));
        assert_eq!(t.dims(), [2, 8, 3]);
    }

    #[test]
    fn cells_follow_the_grid_in_row_major_order() {
        let device = Device::flex();
        // [1, C=2, x=2, y=2]: cell (i, j) = (z[0, 0, i, j], z[0, 1, i, j]).
        let z = Tensor::<4>::from_floats([[[[0.0, 1.0], [2.0, 3.0]], [[10.0, 11.0], [12.0, 13.0]]]], &device);
        assert_eq!(to_host(cells(z)), vec![0.0, 10.0, 1.0, 11.0, 2.0, 12.0, 3.0, 13.0]);
    }
}
