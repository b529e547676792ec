//! A Kalman filter on `x = [ψ, ω]` (yaw, yaw rate) with a constant angular velocity model,
//! wrapped yaw innovations, zero-velocity (ZUPT) pseudo-measurements and a Rauch–Tung–Striebel
//! smoother.
//!
//! Model, step `Δt`: `F = [[1, Δt], [0, 1]]`, `Q = q·[[Δt³/3, Δt²/2], [Δt²/2, Δt]]` (white
//! angular acceleration of spectral density `q`, rad²/s³). Yaw measurement `H = [1, 0]`,
//! variance `r`; a yaw-rate measurement (gyro) or a ZUPT pseudo-measurement `ω = 0` uses
//! `H = [0, 1]`. Yaw differences are wrapped to (-π, π] wherever they are formed.

use crate::pose::wrap_angle;

type Mat = [[f64; 2]; 2];

fn mul(a: &Mat, b: &Mat) -> Mat {
    std::array::from_fn(|i| std::array::from_fn(|j| a[i][0] * b[0][j] + a[i][1] * b[1][j]))
}

fn transpose(a: &Mat) -> Mat {
    [[a[0][0], a[1][0]], [a[0][1], a[1][1]]]
}

fn add(a: &Mat, b: &Mat) -> Mat {
    std::array::from_fn(|i| std::array::from_fn(|j| a[i][j] + b[i][j]))
}

fn sub(a: &Mat, b: &Mat) -> Mat {
    std::array::from_fn(|i| std::array::from_fn(|j| a[i][j] - b[i][j]))
}

fn inverse(a: &Mat) -> Mat {
    let det = a[0][0] * a[1][1] - a[0][1] * a[1][0];
    [[a[1][1] / det, -a[0][1] / det], [-a[1][0] / det, a[0][0] / det]]
}

/// Noise parameters of the filter.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct YawFilterConfig {
    /// `q`: spectral density of the angular acceleration noise, rad²/s³.
    pub q: f64,
    /// Variance of a yaw measurement, rad².
    pub r_yaw: f64,
    /// Variance of a yaw-rate measurement (gyro), rad²/s².
    pub r_rate: f64,
    /// Variance of the ZUPT pseudo-measurement `ω = 0`, rad²/s².
    pub r_zupt: f64,
}

/// The filter's state and covariance at one sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct YawEstimate {
    /// `[ψ, ω]`: yaw (rad, wrapped) and yaw rate (rad/s).
    pub x: [f64; 2],
    pub p: Mat,
}

/// The filter, run over a whole log.
#[derive(Debug, Clone, PartialEq)]
pub struct YawFilter {
    pub config: YawFilterConfig,
    /// Filtered estimates, one per sample.
    pub filtered: Vec<YawEstimate>,
    /// Predicted estimates (before that sample's updates); `predicted[0]` is the prior.
    pub predicted: Vec<YawEstimate>,
    /// `Δt` into each sample (`dts[0]` unused).
    dts: Vec<f64>,
}

impl YawFilter {
    fn update(e: &mut YawEstimate, row: usize, innovation: f64, r: f64) {
        // H selects state `row`: S = P[row][row] + r, K = P[:, row] / S.
        let s = e.p[row][row] + r;
        let k = [e.p[0][row] / s, e.p[1][row] / s];
        e.x = [wrap_angle(e.x[0] + k[0] * innovation), e.x[1] + k[1] * innovation];
        let p_row = e.p[row];
        e.p = std::array::from_fn(|i| std::array::from_fn(|j| e.p[i][j] - k[i] * p_row[j]));
    }

    /// Runs the filter. Sample `k` has time `times[k]`, an optional yaw measurement `yaw[k]`, an
    /// optional yaw-rate measurement `rate[k]`, and `zupt[k]` when the robot is stationary. The
    /// first sample updates the prior `(x0, p0)` without a prediction. Slices must have equal
    /// lengths and times must increase (checked by the caller).
    pub fn run(
        config: YawFilterConfig,
        times: &[f64],
        yaw: &[Option<f64>],
        rate: &[Option<f64>],
        zupt: &[bool],
        x0: [f64; 2],
        p0: Mat,
    ) -> Self {
        let n = times.len();
        let (mut filtered, mut predicted, mut dts) =
            (Vec::with_capacity(n), Vec::with_capacity(n), vec![0.0; n]);
        let mut e = YawEstimate { x: [wrap_angle(x0[0]), x0[1]], p: p0 };
        for k in 0..n {
            if k > 0 {
                let dt = times[k] - times[k - 1];
                dts[k] = dt;
                let f = [[1.0, dt], [0.0, 1.0]];
                let q = config.q;
                let qm = [[q * dt.powi(3) / 3.0, q * dt * dt / 2.0], [q * dt * dt / 2.0, q * dt]];
                e = YawEstimate {
                    x: [wrap_angle(e.x[0] + dt * e.x[1]), e.x[1]],
                    p: add(&mul(&mul(&f, &e.p), &transpose(&f)), &qm),
                };
            }
            predicted.push(e);
            if let Some(z) = yaw[k] {
                let innovation = wrap_angle(z - e.x[0]);
                Self::update(&mut e, 0, innovation, config.r_yaw);
            }
            if let Some(w) = rate[k] {
                let innovation = w - e.x[1];
                Self::update(&mut e, 1, innovation, config.r_rate);
            }
            if zupt[k] {
                let innovation = -e.x[1];
                Self::update(&mut e, 1, innovation, config.r_zupt);
            }
            filtered.push(e);
        }
        Self { config, filtered, predicted, dts }
    }

    /// The Rauch–Tung–Striebel smoothed estimates (wrapped yaw differences in the backward
    /// pass).
    pub fn smooth(&self) -> Vec<YawEstimate> {
        let n = self.filtered.len();
        let mut smoothed = self.filtered.clone();
        for k in (0..n.saturating_sub(1)).rev() {
            let dt = self.dts[k + 1];
            let f = [[1.0, dt], [0.0, 1.0]];
            let (fk, pred, next) = (&self.filtered[k], &self.predicted[k + 1], smoothed[k + 1]);
            let c = mul(&mul(&fk.p, &transpose(&f)), &inverse(&pred.p));
            let delta = [wrap_angle(next.x[0] - pred.x[0]), next.x[1] - pred.x[1]];
            let x = [
                wrap_angle(fk.x[0] + c[0][0] * delta[0] + c[0][1] * delta[1]),
                fk.x[1] + c[1][0] * delta[0] + c[1][1] * delta[1],
            ];
            let p = add(&fk.p, &mul(&mul(&c, &sub(&next.p, &pred.p)), &transpose(&c)));
            smoothed[k] = YawEstimate { x, p };
        }
        smoothed
    }
}
