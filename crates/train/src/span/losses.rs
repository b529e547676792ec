//! The stage losses (paper §3.2–3.4): `L_occ` = BCE + Lovász hinge on the decoded occupancy of the
//! annotated rows only, `L_latent = mean ‖Enc(O_GT) − z_out‖²` (target detached) over them,
//! `L_act = mean over rows and waypoints of ‖T_GT − T‖²`, `L_qa` = cross entropy over answer
//! tokens. Rows without occupancy are never selected, so their missing labels enter no
//! gradient.

use burn::prelude::*;
use burn::tensor::activation::log_softmax;
use model::span_nav::{NavOutput, Occupancy, QaOutput};
use occ_vqvae::loss::{bce_with_logits, lovasz_hinge};

use crate::config::StageLossWeights;

/// Which terms a stage uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StageKind {
    /// Teacher forcing: `L_occ + L_latent + L_act + L_qa`.
    One,
    /// Student forcing: `L_occ + L_act + L_qa`.
    Two,
}

/// One micro-batch's loss and its terms (host values for the log).
pub struct Losses {
    pub total: Tensor<1>,
    /// `(name, value)` of every term, unweighted.
    pub terms: Vec<(&'static str, Tensor<1>)>,
}

/// Rows `rows` of a `[B, …]` tensor.
pub fn rows<const D: usize>(t: Tensor<D>, rows: &[usize]) -> Tensor<D> {
    let device = t.device();
    let idx: Vec<i64> = rows.iter().map(|&r| r as i64).collect();
    t.select(0, Tensor::<1, Int>::from_data(TensorData::new(idx, [rows.len()]), &device))
}

/// `L_occ` over the annotated rows (zero, with no graph, when there are none).
pub fn occupancy_loss(logits: &Tensor<4>, occupancy: Option<&Occupancy>) -> Tensor<1> {
    match occupancy {
        Some(o) if !o.rows.is_empty() => {
            let picked = rows(logits.clone(), &o.rows);
            bce_with_logits(picked.clone(), o.grids.clone()) + lovasz_hinge(picked, o.grids.clone(), true)
        }
        _ => Tensor::zeros([1], &logits.device()),
    }
}

/// `L_latent` over the annotated rows.
pub fn latent_loss(
    z_out: &Tensor<4>,
    z_target: Option<&Tensor<4>>,
    occupancy: Option<&Occupancy>,
) -> Tensor<1> {
    match (z_target, occupancy) {
        (Some(target), Some(o)) if !o.rows.is_empty() => {
            (rows(z_out.clone(), &o.rows) - target.clone()).powi_scalar(2).mean().reshape([1])
        }
        _ => Tensor::zeros([1], &z_out.device()),
    }
}

/// `L_act`: squared L2 error per waypoint, averaged over rows and waypoints.
pub fn action_loss(predicted: &Tensor<3>, target: &Tensor<3>) -> Tensor<1> {
    (predicted.clone() - target.clone()).powi_scalar(2).sum_dim(2).mean().reshape([1])
}

/// `L_qa`: mean cross entropy of the answer tokens.
pub fn qa_loss(qa: &QaOutput) -> Tensor<1> {
    let device = qa.logits.device();
    let n = qa.targets.len();
    let targets: Vec<i64> = qa.targets.iter().map(|&t| i64::from(t)).collect();
    let index = Tensor::<2, Int>::from_data(TensorData::new(targets, [n, 1]), &device);
    log_softmax(qa.logits.clone(), 1).gather(1, index).mean().neg().reshape([1])
}

/// The weighted stage loss of a navigation output (and a QA output when the batch has QA).
pub fn stage_loss(
    kind: StageKind,
    weights: &StageLossWeights,
    nav: &NavOutput,
    occupancy: Option<&Occupancy>,
    trajectories: &Tensor<3>,
    qa: Option<&QaOutput>,
) -> Losses {
    let mut terms = vec![("act", action_loss(&nav.trajectory, trajectories), weights.act)];
    if let (Some(logits), Some(z_out)) = (&nav.occupancy_logits, &nav.z_out) {
        terms.push(("occ", occupancy_loss(logits, occupancy), weights.occ));
        if kind == StageKind::One {
            terms.push(("latent", latent_loss(z_out, nav.z_target.as_ref(), occupancy), weights.latent));
        }
    }
    if let Some(vq) = &nav.vq_loss {
        terms.push(("vq", vq.clone().reshape([1]), weights.vq));
    }
    if let Some(qa) = qa {
        terms.push(("qa", qa_loss(qa), weights.qa));
    }
    let total =
        terms.iter().map(|(_, t, w)| t.clone().mul_scalar(*w)).reduce(|a, b| a + b).expect("at least L_act");
    Losses { total, terms: terms.into_iter().map(|(n, t, _)| (n, t)).collect() }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn logits(device: &Device) -> Tensor<4> {
        Tensor::<4>::random([3, 2, 4, 3], burn::tensor::Distribution::Normal(0.0, 1.0), device).require_grad()
    }

    #[test]
    fn unannotated_rows_get_no_occupancy_gradient() {
        let device = Device::flex().autodiff();
        let l = logits(&device);
        let targets = Tensor::<4>::ones([1, 2, 4, 3], &device);
        let o = Occupancy { grids: targets, rows: vec![1] };
        let grads = occupancy_loss(&l, Some(&o)).backward();
        let g = l.grad(&grads).unwrap();
        let mass = |r: usize| g.clone().narrow(0, r, 1).abs().sum().into_scalar::<f32>();
        assert_eq!((mass(0), mass(2)), (0.0, 0.0), "rows without labels get exactly zero gradient");
        assert!(mass(1) > 0.0);
        // No annotated row: the loss is exactly 0.
        assert_eq!(occupancy_loss(&l, None).into_scalar::<f32>(), 0.0);
        let none = Occupancy { grids: Tensor::zeros([0, 2, 4, 3], &device), rows: vec![] };
        assert_eq!(occupancy_loss(&l, Some(&none)).into_scalar::<f32>(), 0.0);
    }

    #[test]
    fn the_terms_match_their_formulas() {
        let device = Device::flex();
        let p = Tensor::<3>::from_floats([[[1.0, 2.0, 0.0]], [[0.0, 0.0, 1.0]]], &device);
        let t = Tensor::<3>::zeros([2, 1, 3], &device);
        // ‖(1, 2, 0)‖² = 5 and ‖(0, 0, 1)‖² = 1: mean 3.
        assert_eq!(action_loss(&p, &t).into_scalar::<f32>(), 3.0);
        let qa = QaOutput {
            logits: Tensor::<2>::from_floats([[0.0, 0.0], [2.0, 0.0]], &device),
            targets: vec![0, 1],
        };
        let want = (2f32.ln() + (1.0 + 2f32.exp()).ln() - 0.0) / 2.0;
        assert!((qa_loss(&qa).into_scalar::<f32>() - want).abs() < 1e-6);
    }
}
