//! Gradient clipping by the global L2 norm over all parameters (burn's own clipping works per
//! parameter).

use burn::module::{Module, ModuleVisitor, Param};
use burn::optim::GradientsParams;
use burn::prelude::*;

/// Collects `Σ g²` of every float parameter's gradient, on the device.
struct SquaredNorms<'a> {
    grads: &'a GradientsParams,
    sums: Vec<Tensor<1>>,
}

impl ModuleVisitor for SquaredNorms<'_> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        if let Some(g) = self.grads.get::<D>(param.id) {
            self.sums.push(g.powi_scalar(2).sum());
        }
    }
}

/// Multiplies every float parameter's gradient by `factor`.
struct Scale<'a> {
    grads: &'a mut GradientsParams,
    factor: f64,
}

impl ModuleVisitor for Scale<'_> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        if let Some(g) = self.grads.remove::<D>(param.id) {
            self.grads.register(param.id, g.mul_scalar(self.factor));
        }
    }
}

/// The global L2 norm of `module`'s gradients in `grads` (one host sync).
pub fn global_norm<M: Module>(module: &M, grads: &GradientsParams) -> f64 {
    let mut norms = SquaredNorms { grads, sums: Vec::new() };
    module.visit(&mut norms);
    if norms.sums.is_empty() {
        return 0.0;
    }
    f64::from(Tensor::cat(norms.sums, 0).sum().into_scalar::<f32>()).sqrt()
}

/// Scales `grads` so that their global norm is at most `max_norm`; returns the norm before
/// clipping. `max_norm <= 0` only measures.
pub fn clip_global_norm<M: Module>(module: &M, grads: &mut GradientsParams, max_norm: f64) -> f64 {
    let norm = global_norm(module, grads);
    if max_norm > 0.0 && norm > max_norm {
        module.visit(&mut Scale { grads, factor: max_norm / (norm + 1e-6) });
    }
    norm
}

#[cfg(test)]
mod tests {
    use burn::nn::{Linear, LinearConfig};

    use super::*;

    #[derive(Module, Debug)]
    struct Two {
        a: Linear,
        b: Linear,
    }

    fn grads_of(two: &Two, device: &Device) -> GradientsParams {
        let x = Tensor::<2>::from_floats([[1.0, -2.0, 0.5], [0.3, 0.1, -1.0]], device);
        let y = two.b.forward(two.a.forward(x));
        GradientsParams::from_grads(y.powi_scalar(2).sum().backward(), two)
    }

    fn host(t: Option<Tensor<2>>) -> Vec<f32> {
        t.map(|t| t.into_data().convert::<f32>().try_to_vec::<f32>().unwrap()).unwrap_or_default()
    }

    #[test]
    fn global_norm_equals_brute_force_and_clipping_reaches_the_bound() {
        let device = Device::flex().autodiff();
        device.seed(5);
        let two = Two { a: LinearConfig::new(3, 4).init(&device), b: LinearConfig::new(4, 2).init(&device) };
        let mut grads = grads_of(&two, &device);
        let mut all: Vec<f32> = Vec::new();
        for linear in [&two.a, &two.b] {
            all.extend(host(grads.get::<2>(linear.weight.id)));
            let bias = linear.bias.as_ref().unwrap();
            all.extend(
                grads.get::<1>(bias.id).unwrap().into_data().convert::<f32>().try_to_vec::<f32>().unwrap(),
            );
        }
        let brute = all.iter().map(|g| f64::from(*g).powi(2)).sum::<f64>().sqrt();
        let norm = global_norm(&two, &grads);
        assert!((norm - brute).abs() < 1e-5 * brute, "{norm} vs {brute}");

        // Above the bound: scaled to it, directions kept.
        let before = host(grads.get::<2>(two.a.weight.id));
        let returned = clip_global_norm(&two, &mut grads, brute / 4.0);
        assert!((returned - brute).abs() < 1e-5 * brute);
        assert!((global_norm(&two, &grads) - brute / 4.0).abs() < 1e-4 * brute);
        let after = host(grads.get::<2>(two.a.weight.id));
        for (b, a) in before.iter().zip(&after) {
            assert!((a - b / 4.0).abs() < 1e-5, "{a} vs {b}/4");
        }
        // Below the bound: untouched.
        let unchanged = host(grads.get::<2>(two.a.weight.id));
        clip_global_norm(&two, &mut grads, brute);
        assert_eq!(host(grads.get::<2>(two.a.weight.id)), unchanged);
    }
}
