//! Occupancy losses: numerically stable binary cross-entropy with logits and the binary Lovász
//! hinge (Berman et al., the reference `lovasz_losses.py`), per sample or over the whole batch.
//! On the CPU backends (`flex`, `ndarray`) in `f32` both run as the project's kernels
//! ([`loss_kernel`](crate::loss_kernel)); elsewhere (wgpu) as the burn operations written here.

use burn::prelude::*;
use burn::tensor::activation;

use crate::cpu_kernels::{OccupancyLoss, occupancy_loss};

/// Binary cross-entropy with logits, mean over every element:
/// `mean(softplus(x) − x·z)` (= `max(x, 0) − x·z + log(1 + exp(−|x|))`), stable for any logit and
/// with the exact gradient `σ(x) − z` everywhere, `x = 0` included. `targets` are 0/1 floats of
/// the same shape. Returns a `[1]` tensor.
pub fn bce_with_logits<const D: usize>(logits: Tensor<D>, targets: Tensor<D>) -> Tensor<1> {
    if logits.shape().num_elements() == 0 {
        return bce_operations(logits.flatten(0, D - 1), targets.flatten(0, D - 1));
    }
    let rows = |t: Tensor<D>| t.flatten::<1>(0, D - 1).unsqueeze::<2>();
    occupancy_loss(rows(logits), rows(targets), OccupancyLoss::Bce, |logits, targets| {
        bce_operations(logits.flatten(0, 1), targets.flatten(0, 1))
    })
}

/// [`bce_with_logits`] in burn's operations.
fn bce_operations(logits: Tensor<1>, targets: Tensor<1>) -> Tensor<1> {
    (activation::softplus(logits.clone(), 1.0) - logits * targets).mean()
}

/// The Lovász extension's gradient for labels sorted by decreasing error, along the last axis
/// (`[P]`, or one row per sample `[N, P]`):
/// `jaccard_i = 1 − (g − cumsum(gt)_i) / (g + cumsum(1 − gt)_i)` and its discrete derivative.
/// With no positives it is `[1, 0, …, 0]`; with all positives `[1/P, …]`.
pub fn lovasz_grad<const D: usize>(gt_sorted: Tensor<D>) -> Tensor<D> {
    let last = D - 1;
    let positives = gt_sorted.clone().sum_dim(last);
    let intersection = positives.clone() - gt_sorted.clone().cumsum(last);
    let union = positives + gt_sorted.neg().add_scalar(1.0).cumsum(last);
    let jaccard = intersection.div(union).neg().add_scalar(1.0);
    let n = jaccard.dims()[last];
    if n < 2 {
        return jaccard;
    }
    let head = jaccard.clone().narrow(last, 0, 1);
    let tail = jaccard.clone().narrow(last, 1, n - 1) - jaccard.narrow(last, 0, n - 1);
    Tensor::cat(vec![head, tail], last)
}

/// The mean over rows of the flat binary Lovász hinge of each row of `logits` `[N, P]` against
/// 0/1 `labels` `[N, P]`, `N > 0`, as `[1]`.
fn lovasz_hinge_rows(logits: Tensor<2>, labels: Tensor<2>) -> Tensor<1> {
    if logits.dims()[1] == 0 {
        return Tensor::zeros([1], &logits.device());
    }
    occupancy_loss(logits, labels, OccupancyLoss::LovaszRows, |logits, labels| {
        lovasz_rows_operations(logits, labels).mean()
    })
}

/// Each row's flat Lovász hinge in burn's operations, `[N, 1]`; the rows are sorted together
/// (one sort along the last axis).
fn lovasz_rows_operations(logits: Tensor<2>, labels: Tensor<2>) -> Tensor<2> {
    let signs = labels.clone().mul_scalar(2.0).sub_scalar(1.0);
    let errors = (logits * signs).neg().add_scalar(1.0);
    let (sorted, perm) = errors.sort_descending_with_indices(1);
    let gt_sorted = labels.gather(1, perm);
    (activation::relu(sorted) * lovasz_grad(gt_sorted).detach()).sum_dim(1)
}

/// Binary Lovász hinge of flat `logits` `[P]` against 0/1 `labels` `[P]`:
/// `dot(relu(sorted errors), lovasz_grad(sorted labels))` with hinge errors `1 − logit·sign`.
/// Gradients flow through the errors, not through the Lovász gradient. Zero for `P = 0`; with no
/// positive voxel it is the largest false-positive margin `relu(max(1 + logit))`.
pub fn lovasz_hinge_flat(logits: Tensor<1>, labels: Tensor<1>) -> Tensor<1> {
    if logits.dims()[0] == 0 {
        return Tensor::zeros([1], &logits.device());
    }
    lovasz_hinge_rows(logits.unsqueeze(), labels.unsqueeze())
}

/// Binary Lovász hinge of `logits` against 0/1 `labels` of shape `[batch, …]`: the mean over
/// samples of each sample's flat loss (`per_sample`), or one flat loss over the whole batch.
pub fn lovasz_hinge<const D: usize>(logits: Tensor<D>, labels: Tensor<D>, per_sample: bool) -> Tensor<1> {
    if !per_sample {
        return lovasz_hinge_flat(logits.flatten(0, D - 1), labels.flatten(0, D - 1));
    }
    if logits.dims()[0] == 0 {
        return Tensor::zeros([1], &logits.device());
    }
    lovasz_hinge_rows(logits.flatten(1, D - 1), labels.flatten(1, D - 1))
}

#[cfg(test)]
mod tests {
    use burn::tensor::Distribution;

    use super::*;

    fn values(t: Tensor<1>) -> Vec<f32> {
        t.into_data().try_to_vec::<f32>().unwrap()
    }

    /// The kernels (flex) against the burn operations (the path wgpu takes), values
    /// and gradients, on random rows.
    #[test]
    fn the_kernels_equal_the_operations() {
        let device = Device::flex().autodiff();
        device.seed(3);
        let logits = Tensor::<2>::random([3, 203], Distribution::Normal(0.0, 2.0), &device);
        let labels = Tensor::<2>::random([3, 203], Distribution::Bernoulli(0.3), &device);
        type Losses = (fn(Tensor<2>, Tensor<2>) -> Tensor<1>, fn(Tensor<2>, Tensor<2>) -> Tensor<1>);
        let cases: [(&str, Losses); 2] = [
            ("bce", (|x, y| bce_with_logits(x, y), |x, y| bce_operations(x.flatten(0, 1), y.flatten(0, 1)))),
            ("lovasz", (lovasz_hinge_rows, |x, y| lovasz_rows_operations(x, y).mean())),
        ];
        for (name, (kernel, operations)) in cases {
            let (x_kernel, x_ops) = (logits.clone().require_grad(), logits.clone().require_grad());
            let (value, expected) =
                (kernel(x_kernel.clone(), labels.clone()), operations(x_ops.clone(), labels.clone()));
            let (v, e) = (values(value.clone())[0], values(expected.clone())[0]);
            assert!((v - e).abs() < 1e-5 * e.abs().max(1.0), "{name}: {v} vs {e}");
            let (grads, grads_ops) = (value.backward(), expected.backward());
            let gradient = values(x_kernel.grad(&grads).unwrap().flatten(0, 1));
            let expected = values(x_ops.grad(&grads_ops).unwrap().flatten(0, 1));
            let scale = expected.iter().fold(0.0f32, |m, g| m.max(g.abs()));
            for (g, e) in gradient.iter().zip(&expected) {
                assert!((g - e).abs() <= 1e-5 * scale, "{name}: {g} vs {e}");
            }
        }
    }
}
