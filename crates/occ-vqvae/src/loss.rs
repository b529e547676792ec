//! Occupancy losses: numerically stable binary cross-entropy with logits and the binary Lovász
//! hinge (Berman et al., the reference `lovasz_losses.py`), per sample or over the whole batch.

use burn::prelude::*;
use burn::tensor::activation;

/// Binary cross-entropy with logits, mean over every element:
/// `mean(softplus(x) − x·z)` (= `max(x, 0) − x·z + log(1 + exp(−|x|))`), stable for any logit and
/// with the exact gradient `σ(x) − z` everywhere, `x = 0` included. `targets` are 0/1 floats of
/// the same shape. Returns a `[1]` tensor.
pub fn bce_with_logits<const D: usize>(logits: Tensor<D>, targets: Tensor<D>) -> Tensor<1> {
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

/// The flat binary Lovász hinge of each row of `logits` `[N, P]` against 0/1 `labels` `[N, P]`,
/// as `[N, 1]`; the rows are sorted together (one sort along the last axis).
fn lovasz_hinge_rows(logits: Tensor<2>, labels: Tensor<2>) -> Tensor<2> {
    let [n, p] = logits.dims();
    if p == 0 {
        return Tensor::zeros([n, 1], &logits.device());
    }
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
    lovasz_hinge_rows(logits.unsqueeze(), labels.unsqueeze()).reshape([1])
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
    lovasz_hinge_rows(logits.flatten(1, D - 1), labels.flatten(1, D - 1)).mean()
}
