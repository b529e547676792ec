//! The stage losses (paper §3.2–3.4): `L_occ` = BCE + Lovász hinge on the decoded occupancy of the
//! annotated rows only, `L_latent = mean ‖Enc(O_GT) − z_out‖²` (target detached) over them,
//! `L_act = mean over rows and waypoints of ‖T_GT − T‖²` (with a multiple-trajectory head, the
//! closest mode's error plus the scores' cross entropy against that mode), `L_qa` = cross entropy
//! over answer tokens; with a stop output (`action_head.stop`, not in the paper), `L_stop` = binary
//! cross entropy of the stop logit against whether the label is a stop ([`stop_labels`]). Rows
//! without occupancy are never selected, so their missing labels enter no gradient.

use burn::prelude::*;
use burn::tensor::activation::log_softmax;
use model::span_nav::{ActionModes, NavOutput, Occupancy, QaOutput};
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

/// `[B]`: 1 where the label `target [B, M, 3]` is a stop (its last waypoint within `radius`
/// metres of the robot, the closed loop's rule), 0 elsewhere.
pub fn stop_labels(target: &Tensor<3>, radius: f64) -> Tensor<1> {
    let [b, m, _] = target.dims();
    let last = target.clone().narrow(1, m - 1, 1).narrow(2, 0, 2);
    last.powi_scalar(2).sum_dim(2).reshape([b]).lower_elem(radius * radius).float()
}

/// `L_stop`: mean binary cross entropy of the stop logits `[B]` against `labels [B]` (0 or 1).
pub fn stop_loss(logits: &Tensor<1>, labels: Tensor<1>) -> Tensor<1> {
    bce_with_logits(logits.clone(), labels)
}

/// A multiple-trajectory head's `L_act` as two terms, winner takes all: each row's error is its
/// closest mode's (`action_loss` per mode) plus `other_modes` (`ε`) times the mean error of its
/// other modes (with `ε = 0` they get no gradient from the row), and the scores learn which mode
/// is closest by cross entropy. Returns `(regression, mode cross entropy)`, row means.
pub fn multi_mode_action_loss(
    modes: &ActionModes,
    target: &Tensor<3>,
    other_modes: f64,
) -> (Tensor<1>, Tensor<1>) {
    let [b, k, _, _] = modes.trajectories.dims();
    let errors = (modes.trajectories.clone() - target.clone().unsqueeze_dim::<4>(1))
        .powi_scalar(2)
        .sum_dim(3)
        .mean_dim(2)
        .reshape([b, k]);
    let winner = errors.clone().detach().argmin(1);
    let closest = errors.clone().gather(1, winner.clone()).mean();
    let regression = if other_modes == 0.0 || k == 1 {
        closest
    } else {
        // Every row has K − 1 other modes: their errors are all errors less the closest ones.
        let others = (errors.sum() - closest.clone().mul_scalar(b as f64)).div_scalar((b * (k - 1)) as f64);
        closest + others.mul_scalar(other_modes)
    };
    (regression.reshape([1]), cross_entropy(modes.logits.clone(), winner))
}

/// Mean cross entropy of `logits [N, C]` against the classes `targets [N, 1]`.
fn cross_entropy(logits: Tensor<2>, targets: Tensor<2, Int>) -> Tensor<1> {
    log_softmax(logits, 1).gather(1, targets).mean().neg().reshape([1])
}

/// `L_qa`: mean cross entropy of the answer tokens.
pub fn qa_loss(qa: &QaOutput) -> Tensor<1> {
    let device = qa.logits.device();
    let n = qa.targets.len();
    let targets: Vec<i64> = qa.targets.iter().map(|&t| i64::from(t)).collect();
    cross_entropy(qa.logits.clone(), Tensor::<2, Int>::from_data(TensorData::new(targets, [n, 1]), &device))
}

/// The weighted stage loss of a navigation output (and a QA output when the batch has QA); a label
/// is a stop within `stop_radius` metres (`action_head.stop_radius`).
pub fn stage_loss(
    kind: StageKind,
    weights: &StageLossWeights,
    nav: &NavOutput,
    occupancy: Option<&Occupancy>,
    trajectories: &Tensor<3>,
    stop_radius: f64,
    qa: Option<&QaOutput>,
) -> Losses {
    let mut terms = match &nav.modes {
        None => vec![("act", action_loss(&nav.trajectory, trajectories), weights.act)],
        Some(modes) => {
            let (regression, cross_entropy) =
                multi_mode_action_loss(modes, trajectories, weights.other_modes);
            vec![("act", regression, weights.act), ("act_mode", cross_entropy, weights.act)]
        }
    };
    if let (Some(logits), Some(z_out)) = (&nav.occupancy_logits, &nav.z_out) {
        terms.push(("occ", occupancy_loss(logits, occupancy), weights.occ));
        if kind == StageKind::One {
            terms.push(("latent", latent_loss(z_out, nav.z_target.as_ref(), occupancy), weights.latent));
        }
    }
    if let Some(logits) = &nav.stop_logits {
        terms.push(("stop", stop_loss(logits, stop_labels(trajectories, stop_radius)), weights.stop));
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

    #[test]
    fn stop_labels_and_their_loss_match_their_definitions() {
        let device = Device::flex();
        // Last waypoints 0.1 m, 0.3 m and (0.15, 0.2) = 0.25 m away: only the first is within a
        // radius of 0.25 m (the last lies on it, which is not within).
        let t = Tensor::<3>::from_floats(
            [
                [[0.5, 0.0, 0.0], [0.1, 0.0, 3.0]],
                [[0.0, 0.0, 0.0], [0.0, -0.3, 0.0]],
                [[0.0, 0.0, 0.0], [0.15, 0.2, 0.0]],
            ],
            &device,
        );
        let labels = stop_labels(&t, 0.25);
        assert_eq!(labels.clone().into_data().try_to_vec::<f32>().unwrap(), [1.0, 0.0, 0.0]);
        let logits = Tensor::<1>::from_floats([2.0, -1.0, 0.5], &device);
        // BCE: −[y ln σ(l) + (1 − y) ln(1 − σ(l))] = softplus(l) − l·y, averaged.
        let softplus = |l: f32| (1.0 + l.exp()).ln();
        let want = (softplus(2.0) - 2.0 + softplus(-1.0) + softplus(0.5)) / 3.0;
        assert!((stop_loss(&logits, labels).into_scalar::<f32>() - want).abs() < 1e-6);
    }

    fn modes(trajectories: [[[f32; 3]; 2]; 2], logits: [[f32; 2]; 2], device: &Device) -> ActionModes {
        ActionModes {
            trajectories: Tensor::<3>::from_floats(trajectories, device).reshape([2, 2, 1, 3]).require_grad(),
            logits: Tensor::<2>::from_floats(logits, device),
        }
    }

    #[test]
    fn the_multi_mode_loss_is_the_closest_modes_error_and_the_scores_cross_entropy() {
        let device = Device::flex().autodiff();
        // Row 0: errors 1 and 9 (mode 0 is closest); row 1: errors 4 and 1 (mode 1).
        let m = modes(
            [[[1.0, 0.0, 0.0], [0.0, 3.0, 0.0]], [[2.0, 0.0, 0.0], [0.0, 0.0, 1.0]]],
            [[0.0, 1.0], [0.0, 0.0]],
            &device,
        );
        let target = Tensor::<3>::zeros([2, 1, 3], &device);
        let (regression, cross_entropy) = multi_mode_action_loss(&m, &target, 0.0);
        let want = ((1.0 + 1f32.exp()).ln() + 2f32.ln()) / 2.0;
        assert!((cross_entropy.into_scalar::<f32>() - want).abs() < 1e-6);
        assert_eq!(regression.clone().into_scalar::<f32>(), 1.0);
        // Only the closest mode of each row is pulled towards the label.
        let grad =
            m.trajectories.grad(&regression.backward()).unwrap().into_data().try_to_vec::<f32>().unwrap();
        assert_eq!(grad, [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]);
        // Relaxed: the other modes' errors (9 and 4) enter at weight 0.1, and their gradient too.
        let (relaxed, _) = multi_mode_action_loss(&m, &target, 0.1);
        assert!((relaxed.clone().into_scalar::<f32>() - (1.0 + 0.1 * 6.5)).abs() < 1e-6);
        let grad = m.trajectories.grad(&relaxed.backward()).unwrap().into_data().try_to_vec::<f32>().unwrap();
        let want = [1.0, 0.0, 0.0, 0.0, 0.3, 0.0, 0.2, 0.0, 0.0, 0.0, 0.0, 1.0];
        assert!(grad.iter().zip(want).all(|(g, w)| (g - w).abs() < 1e-6), "{grad:?}");
    }

    /// The `y` of the head's plan and of its modes for one input after `steps` AdamW steps on labels
    /// that go left (`y = 1`) for half the rows and right (`y = −1`) for the other half.
    fn trained_on_left_or_right(modes: usize, steps: usize) -> (f32, Vec<f32>) {
        use burn::optim::{AdamWConfig, GradientsParams};
        use model::span_nav::projector::ActionHead;
        let device = Device::flex().autodiff();
        device.seed(5);
        let input = Tensor::<2>::random([1, 8], burn::tensor::Distribution::Normal(0.0, 1.0), &device)
            .repeat_dim(0, 8);
        let sides: Vec<f32> = (0..8).flat_map(|r| [0.0, if r % 2 == 0 { 1.0 } else { -1.0 }, 0.0]).collect();
        let target = Tensor::<3>::from_data(TensorData::new(sides, [8, 1, 3]), &device);
        let mut head = ActionHead::new(8, 16, 2, 1, modes, false, &device);
        let mut optimizer = AdamWConfig::new().with_weight_decay(0.0).init();
        let loss = |head: &ActionHead| {
            let out = head.forward(input.clone(), None);
            match &out.modes {
                None => action_loss(&out.trajectory, &target),
                Some(m) => {
                    let (regression, cross_entropy) = multi_mode_action_loss(m, &target, 0.0);
                    regression + cross_entropy
                }
            }
        };
        for _ in 0..steps {
            let grads = GradientsParams::from_grads(loss(&head).backward(), &head);
            head = optimizer.step(1e-2, head, grads);
        }
        let out = head.forward(input.narrow(0, 0, 1), None);
        let y = |t: Tensor<3>| t.narrow(2, 1, 1).into_data().try_to_vec::<f32>().unwrap();
        let mode_ys = out.modes.map(|m| y(m.trajectories.reshape([1, modes, 3]))).unwrap_or_default();
        (y(out.trajectory)[0], mode_ys)
    }

    #[test]
    fn one_regressed_plan_averages_left_and_right_where_two_modes_keep_both() {
        let (single, _) = trained_on_left_or_right(1, 300);
        assert!(single.abs() < 0.05, "the single plan is the mean, y = {single}");
        let (plan, mut ys) = trained_on_left_or_right(2, 300);
        ys.sort_by(f32::total_cmp);
        assert!((ys[0] + 1.0).abs() < 0.05 && (ys[1] - 1.0).abs() < 0.05, "modes at y = {ys:?}");
        assert!((plan.abs() - 1.0).abs() < 0.05, "the plan commits to one side, y = {plan}");
    }
}
