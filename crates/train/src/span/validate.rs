//! A stage's validation: `L_act` planned as at inference and reading `Enc(O_GT)`, occupancy,
//! IoU and `L_latent` against the best constant map, `L_qa` and `L_stop`.

use anyhow::Result;
use burn::prelude::*;
use model::span_nav::{Forcing, SpanNav};
use occ_vqvae::pretrain::IouCounts;

use super::batch::Inputs;
use super::losses::{latent_loss, occupancy_loss, qa_loss, stop_labels, stop_loss};
use super::samples::{Augment, batch_rng};
use crate::config::{StageRun, TrainConfig};

pub(super) struct Validation {
    pub(super) act: f64,
    pub(super) act_teacher: Option<f64>,
    pub(super) occ: Option<f64>,
    pub(super) iou: Option<f64>,
    pub(super) latent: Option<f64>,
    pub(super) latent_constant: Option<f64>,
    pub(super) qa: Option<f64>,
    pub(super) stop: Option<f64>,
}

/// Per-cell running sums of latent maps `[C_z, x, y]`, for the best constant map's error.
#[derive(Default)]
struct LatentSpread {
    /// `(Σ z, Σ z²)` over the maps added.
    sums: Option<(Tensor<3>, Tensor<3>)>,
    maps: usize,
}

impl LatentSpread {
    /// Adds the maps `[A, C_z, x, y]`.
    fn add(&mut self, maps: &Tensor<4>) {
        let [a, c, x, y] = maps.dims();
        let sum = maps.clone().sum_dim(0).reshape([c, x, y]);
        let squares = maps.clone().powi_scalar(2).sum_dim(0).reshape([c, x, y]);
        self.sums = Some(match self.sums.take() {
            Some((s, q)) => (s + sum, q + squares),
            None => (sum, squares),
        });
        self.maps += a;
    }

    /// The mean squared error of the per-cell mean of the maps added, against them: the lowest
    /// `L_latent` of any prediction that ignores its inputs, on these maps.
    fn constant_error(&self) -> Option<f64> {
        let (sum, squares) = self.sums.clone()?;
        let n = self.maps as f64;
        let mean = sum.div_scalar(n);
        let variance = squares.div_scalar(n) - mean.powi_scalar(2);
        Some(f64::from(variance.mean().into_scalar::<f32>()))
    }
}

/// Validation means on `val_rows` rows: `L_act` planned as at inference (student forcing) and,
/// where every row of a batch has occupancy, with the action reading `Enc(O_GT)` instead
/// (teacher forcing: what perfect perception would give); `L_occ`, occupied IoU and `L_latent`
/// of the annotated rows, with the best constant map's `L_latent` on the same rows; `L_qa`.
pub(super) fn validate(
    model: &SpanNav,
    inputs: &Inputs,
    config: &TrainConfig,
    sc: &StageRun,
    device: &Device,
) -> Result<Validation> {
    let tasks = inputs
        .corpus
        .weighted_tasks(&sc.mix)
        .or_else(|_| inputs.corpus.weighted_tasks(&Default::default()))?;
    // Validation draws from its own stream, the same at the end of every run of a config.
    let mut rng = batch_rng(config.seed, u64::MAX, 0);
    let (mut act, mut occ, mut latent, mut batches, mut occ_batches) = (0.0, 0.0, 0.0, 0usize, 0usize);
    let (mut act_teacher, mut teacher_batches) = (0.0, 0usize);
    let mut stop = None;
    let mut iou = IouCounts::default();
    let mut spread = LatentSpread::default();
    let host = |t: Tensor<1>| f64::from(t.into_scalar::<f32>());
    let mut done = 0;
    while done < sc.val_rows {
        let n = sc.batch_size.min(sc.val_rows - done);
        let drawn =
            inputs.corpus.draw_nav(&tasks, &config.span_nav.history, n, &Augment::default(), &mut rng);
        let nav = inputs.nav(model, &drawn, device)?;
        let out = model.forward(&nav.inputs, nav.occupancy.as_ref(), Forcing::Student)?;
        act += host(super::losses::action_loss(&out.trajectory, &nav.trajectories));
        if let Some(logits) = &out.stop_logits {
            let labels = stop_labels(&nav.trajectories, config.span_nav.action_head.stop_radius);
            *stop.get_or_insert(0.0) += host(stop_loss(logits, labels));
        }
        if let (Some(logits), Some(z_out), Some(o)) = (&out.occupancy_logits, &out.z_out, &nav.occupancy) {
            let target = &model.latent_target(o).expect("an occupancy output has an occupancy path");
            occ += host(occupancy_loss(logits, Some(o)));
            iou.add(super::losses::rows(logits.clone(), &o.rows), o.grids.clone());
            latent += host(latent_loss(z_out, Some(target), Some(o)));
            spread.add(target);
            occ_batches += 1;
            if config.span_nav.cot && o.rows.len() == n {
                let teacher = model.forward(&nav.inputs, Some(o), Forcing::Teacher)?;
                act_teacher += host(super::losses::action_loss(&teacher.trajectory, &nav.trajectories));
                teacher_batches += 1;
            }
        }
        batches += 1;
        done += n;
    }
    let qa = if sc.qa_batch_size > 0 && !inputs.corpus.qa.is_empty() {
        let rows = inputs.corpus.draw_qa(sc.val_rows.min(inputs.corpus.qa.len()).max(1), &mut rng);
        let mut total = 0.0;
        let chunks: Vec<&[usize]> = rows.chunks(sc.qa_batch_size).collect();
        for chunk in &chunks {
            total += host(qa_loss(&model.qa_forward(&inputs.qa(model, chunk, device)?)?));
        }
        Some(total / chunks.len() as f64)
    } else {
        None
    };
    Ok(Validation {
        act: act / batches.max(1) as f64,
        act_teacher: (teacher_batches > 0).then(|| act_teacher / teacher_batches as f64),
        occ: (occ_batches > 0).then(|| occ / occ_batches as f64),
        iou: (occ_batches > 0).then(|| iou.iou()),
        latent: (occ_batches > 0).then(|| latent / occ_batches as f64),
        latent_constant: spread.constant_error(),
        qa,
        stop: stop.map(|s: f64| s / batches.max(1) as f64),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::Distribution;

    #[test]
    fn the_constant_maps_error_is_the_per_cell_variance_over_every_batch() {
        let device = Device::flex();
        let batches: Vec<Tensor<4>> =
            [3, 2].map(|a| Tensor::random([a, 2, 3, 2], Distribution::Normal(0.5, 2.0), &device)).into();
        let mut spread = LatentSpread::default();
        assert_eq!(spread.constant_error(), None);
        batches.iter().for_each(|b| spread.add(b));
        // Brute force: the per-cell mean of all five maps, then the mean squared error to it.
        let all: Vec<f32> = Tensor::cat(batches, 0).into_data().try_to_vec::<f32>().unwrap();
        let cells = 2 * 3 * 2;
        let mean: Vec<f64> =
            (0..cells).map(|c| (0..5).map(|m| f64::from(all[m * cells + c])).sum::<f64>() / 5.0).collect();
        let error = (0..5 * cells).map(|i| (f64::from(all[i]) - mean[i % cells]).powi(2)).sum::<f64>()
            / (5 * cells) as f64;
        let got = spread.constant_error().unwrap();
        assert!((got - error).abs() < 1e-4 * error, "{got} vs {error}");
    }
}
