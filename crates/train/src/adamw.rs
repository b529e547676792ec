//! AdamW as one pass over each parameter on the CPU backends. burn's `AdamW` is about a dozen
//! element-wise tensor operations per parameter, each a full pass over memory with a fresh
//! buffer; at the 2B shape, with its 311 M-parameter embedding, that was 28 % of a stage step. This
//! optimizer reads the parameter, its gradient and both moments once and writes them once, with
//! the same arithmetic in the same order (so its updates equal burn's; a test checks them over
//! several steps), and keeps burn's state type, so checkpoints of either load in the other. Off
//! the CPU backends (wgpu) and with AMSGrad it is burn's `AdamW`.

use burn::optim::{AdamW, AdamWConfig, AdamWState, AdaptiveMomentumState, ModuleOptimizer, Optimizer};
use burn::prelude::*;
use burn::tensor::TensorData;
use occ_vqvae::cpu_kernels::on_kernel_backend;
use rayon::prelude::*;

/// burn's AdamW defaults.
const BETA_1: f32 = 0.9;
const BETA_2: f32 = 0.999;
const EPSILON: f32 = 1e-5;

/// Elements per parallel chunk.
const CHUNK: usize = 1 << 16;

/// AdamW with burn's defaults (β₁ 0.9, β₂ 0.999, ε 1e-5) and decoupled weight decay.
#[derive(Clone)]
pub struct FusedAdamW {
    weight_decay: f32,
    /// For tensors off the CPU backends.
    fallback: AdamW,
}

impl FusedAdamW {
    pub fn new(weight_decay: f32) -> Self {
        Self { weight_decay, fallback: AdamWConfig::new().with_weight_decay(weight_decay).build() }
    }

    /// The module optimizer of [`FusedAdamW::new`]`(weight_decay)`.
    pub fn init(weight_decay: f32) -> ModuleOptimizer {
        ModuleOptimizer::from(Self::new(weight_decay))
    }
}

/// The `f32` values of `tensor`, row-major.
fn values<const D: usize>(tensor: Tensor<D>) -> Vec<f32> {
    tensor.into_data().try_into_vec::<f32>().expect("an f32 tensor, checked by the caller")
}

/// One AdamW update at step `time` (1-based) of `p` in place, with gradient `g` and moments `m`,
/// `v` updated in place: burn's `AdamW::step` element by element.
fn update(p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32], time: i32, lr: f64, weight_decay: f32) {
    let (factor_1, factor_2) = (1.0 - BETA_1, 1.0 - BETA_2);
    let (correction_1, correction_2) = (1f32 - BETA_1.powi(time), 1f32 - BETA_2.powi(time));
    let decay = (1.0 - lr * f64::from(weight_decay)) as f32;
    let lr = lr as f32;
    p.par_chunks_mut(CHUNK)
        .zip(g.par_chunks(CHUNK))
        .zip(m.par_chunks_mut(CHUNK))
        .zip(v.par_chunks_mut(CHUNK))
        .for_each(|(((p, g), m), v)| {
            for i in 0..p.len() {
                m[i] = m[i] * BETA_1 + g[i] * factor_1;
                v[i] = v[i] * BETA_2 + g[i] * g[i] * factor_2;
                let delta = (m[i] / correction_1) / ((v[i] / correction_2).sqrt() + EPSILON);
                p[i] = p[i] * decay - delta * lr;
            }
        });
}

impl Optimizer for FusedAdamW {
    type State<const D: usize> = AdamWState<D>;

    fn step<const D: usize>(
        &self,
        lr: f64,
        tensor: Tensor<D>,
        grad: Tensor<D>,
        state: Option<AdamWState<D>>,
    ) -> (Tensor<D>, Option<AdamWState<D>>) {
        let amsgrad = state.as_ref().is_some_and(|s| s.momentum.max_moment_2.is_some());
        if amsgrad || !on_kernel_backend(tensor.device(), &[tensor.dtype(), grad.dtype()]) {
            return self.fallback.step(lr, tensor, grad, state);
        }
        let (shape, device) = (tensor.shape(), tensor.device());
        let n = shape.num_elements();
        let (time, mut m, mut v) = match state {
            Some(s) => (s.momentum.time + 1, values(s.momentum.moment_1), values(s.momentum.moment_2)),
            // burn's first step sets m = (1 − β₁)·g and v = (1 − β₂)·g², which is the update from zero.
            None => (1, vec![0.0; n], vec![0.0; n]),
        };
        let mut p = values(tensor);
        update(&mut p, &values(grad), &mut m, &mut v, time as i32, lr, self.weight_decay);
        let tensor =
            |values: Vec<f32>| Tensor::<D>::from_data(TensorData::new(values, shape.clone()), &device);
        let momentum =
            AdaptiveMomentumState { time, moment_1: tensor(m), moment_2: tensor(v), max_moment_2: None };
        (tensor(p), Some(AdamWState { momentum }))
    }

    fn to_device<const D: usize>(state: AdamWState<D>, device: &Device) -> AdamWState<D> {
        <AdamW as Optimizer>::to_device(state, device)
    }
}

#[cfg(test)]
mod tests {
    use burn::nn::{Linear, LinearConfig};
    use burn::optim::GradientsParams;
    use burn::tensor::Distribution;

    use super::*;

    /// A linear layer (the same one every call) and a fixed batch.
    fn setup() -> (Linear, Tensor<2>) {
        let device = Device::flex().autodiff();
        device.seed(11);
        let linear = LinearConfig::new(7, 5).init(&device);
        (linear, Tensor::<2>::random([9, 7], Distribution::Normal(0.0, 1.0), &device))
    }

    /// `linear` after steps `steps` of `optimizer` on `x` (a falling rate), and the optimizer.
    fn train(
        mut linear: Linear,
        x: &Tensor<2>,
        mut optimizer: ModuleOptimizer,
        steps: std::ops::Range<usize>,
    ) -> (Linear, ModuleOptimizer) {
        for step in steps {
            let loss = linear.forward(x.clone()).powi_scalar(2).mean();
            let grads = GradientsParams::from_grads(loss.backward(), &linear);
            linear = optimizer.step(1e-2 / (1.0 + step as f64), linear, grads);
        }
        (linear, optimizer)
    }

    fn max_diff(a: &Linear, b: &Linear) -> f32 {
        let (a, b) = (values(a.weight.val().inner()), values(b.weight.val().inner()));
        assert_eq!(a.len(), b.len());
        a.iter().zip(&b).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max)
    }

    #[test]
    fn its_updates_equal_burns_adamw() {
        let (linear, x) = setup();
        for weight_decay in [0.0, 0.1] {
            let burn =
                train(linear.clone(), &x, AdamWConfig::new().with_weight_decay(weight_decay).init(), 0..6).0;
            let fused = train(linear.clone(), &x, FusedAdamW::init(weight_decay), 0..6).0;
            let d = max_diff(&burn, &fused);
            assert!(d <= 1e-7, "weight decay {weight_decay}: differs from burn's AdamW by {d}");
            assert!(max_diff(&linear, &fused) > 1e-3, "it trained");
        }
    }

    #[test]
    fn its_state_continues_in_burns_adamw_and_back() {
        let (linear, x) = setup();
        let burn = || AdamWConfig::new().with_weight_decay(0.1).init();
        let straight = train(linear.clone(), &x, burn(), 0..6).0;
        // Three fused steps, their state loaded into burn's AdamW for three more.
        let (half, fused) = train(linear.clone(), &x, FusedAdamW::init(0.1), 0..3);
        let continued = train(half, &x, burn().load_record(fused.to_record()), 3..6).0;
        let d = max_diff(&straight, &continued);
        assert!(d <= 1e-7, "fused then burn differs from burn throughout by {d}");
        // And the other way round.
        let (half, burns) = train(linear, &x, burn(), 0..3);
        let continued = train(half, &x, FusedAdamW::init(0.1).load_record(burns.to_record()), 3..6).0;
        let d = max_diff(&straight, &continued);
        assert!(d <= 1e-7, "burn then fused differs from burn throughout by {d}");
    }

    #[test]
    fn a_step_matches_the_formula() {
        // One step from zero moments: m = 0.1 g, v = 0.001 g², so the update is
        // lr · g / (|g| + ε / √1) ≈ lr · sign(g), beside the decay.
        let (mut p, g) = (vec![1.0f32, -2.0], vec![0.5f32, -4.0]);
        let (mut m, mut v) = (vec![0.0; 2], vec![0.0; 2]);
        update(&mut p, &g, &mut m, &mut v, 1, 0.1, 0.5);
        for (k, (&p0, &g)) in [1.0f32, -2.0].iter().zip(&g).enumerate() {
            let m_hat = (0.1 * g) / 0.1;
            let v_hat = (0.001 * g * g) / 0.001;
            let want = p0 * 0.95 - 0.1 * m_hat / (v_hat.sqrt() + EPSILON);
            assert!((p[k] - want).abs() < 1e-6, "{k}: {} vs {want}", p[k]);
        }
    }
}
