//! The truncated velocity-obstacle controller of the paper's appendix: candidates sampled in the
//! dynamic window, hard constraints (truncated VO per footprint corner and obstacle, forward
//! rollout against the static map and the predicted obstacles), and the soft objective `J(u)`.

use super::config::{ControllerConfig, Drive, RobotConfig};
use super::crowd::MovingDisc;
use super::footprint::Footprint;
use super::map2::Map2;
use crate::pose::{Placement, Pose2, wrap_angle};

/// A velocity command in the robot frame: `vx` forward and `vy` left in m/s, `omega` in rad/s.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Command {
    pub vx: f64,
    pub vy: f64,
    pub omega: f64,
}

/// The pose reached from `pose` after `t` seconds of constant body-frame command `u` (exact
/// integration on SE(2)).
pub fn integrate(pose: &Pose2, u: &Command, t: f64) -> Pose2 {
    let end = integrate_at(&Placement::new(pose), u, t);
    Pose2::new(end.x, end.y, pose.yaw + u.omega * t)
}

/// [`integrate`] from a placement, as a placement: one sine and cosine (of the turn) instead of
/// three.
pub fn integrate_at(start: &Placement, u: &Command, t: f64) -> Placement {
    let turn = u.omega * t;
    let (st, ct) = turn.sin_cos();
    let (dx, dy) = if turn.abs() < 1e-9 {
        (u.vx * t, u.vy * t)
    } else {
        ((u.vx * st + u.vy * (ct - 1.0)) / u.omega, (u.vx * (1.0 - ct) + u.vy * st) / u.omega)
    };
    let [x, y] = start.to_world([dx, dy]);
    Placement { x, y, sin: start.sin * ct + start.cos * st, cos: start.cos * ct - start.sin * st }
}

/// World-frame velocity of a body point `r` (robot frame) under command `u` at heading `yaw`:
/// `v^c = R(yaw)[vx, vy]ᵀ + ω × R(yaw) r`.
pub fn point_velocity(yaw: f64, u: &Command, r: [f64; 2]) -> [f64; 2] {
    let (s, c) = yaw.sin_cos();
    let (rx, ry) = (c * r[0] - s * r[1], s * r[0] + c * r[1]);
    [c * u.vx - s * u.vy - u.omega * ry, s * u.vx + c * u.vy + u.omega * rx]
}

/// Truncated velocity obstacle test for one point: whether relative velocity `w = v_point −
/// v_obstacle` of a point at relative position `p = p_obstacle − p_point` is closing, inside the
/// cone tangent to the disc of radius `radius` around the obstacle, and reaches that disc within
/// `horizon` seconds. A point already inside the disc is rejected whenever it is closing.
pub fn in_truncated_vo(p: [f64; 2], w: [f64; 2], radius: f64, horizon: f64) -> bool {
    let b = p[0] * w[0] + p[1] * w[1];
    if b <= 0.0 {
        return false; // not closing
    }
    let a = w[0] * w[0] + w[1] * w[1];
    let c = p[0] * p[0] + p[1] * p[1] - radius * radius;
    if c <= 0.0 {
        return true;
    }
    let discriminant = b * b - a * c;
    if discriminant < 0.0 {
        return false; // outside the cone
    }
    (b - discriminant.sqrt()) / a <= horizon
}

/// What the controller wants this step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Desired {
    /// `v_des` in the robot frame, m/s.
    pub v: [f64; 2],
    /// `ω_des`, rad/s.
    pub omega: f64,
    /// `ĝ`: unit world-frame direction from the robot to the local goal.
    pub goal_direction: [f64; 2],
}

/// The controller's choice and what it saw.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Decision {
    pub command: Command,
    /// `J(u)` of the chosen command; infinite for a fallback.
    pub cost: f64,
    /// No candidate met the hard constraints: the command brakes as hard as the limits allow.
    pub fallback: bool,
}

/// Everything the controller looks at in one step.
pub struct Situation<'a> {
    pub pose: Pose2,
    pub velocity: Command,
    pub occupied: &'a Map2<bool>,
    /// Distance to the nearest obstacle of `occupied`, metres.
    pub clearance: &'a Map2<f64>,
    pub obstacles: &'a [MovingDisc],
    pub desired: Desired,
}

/// Candidate values of one velocity axis: `samples` values spread over the dynamic window
/// `[current − step, current + step] ∩ [lo, hi]`, plus the window's value nearest zero (braking).
fn axis_candidates(current: f64, step: f64, lo: f64, hi: f64, samples: usize) -> Vec<f64> {
    let (mut a, mut b) = ((current - step).max(lo), (current + step).min(hi));
    if a > b {
        (a, b) = (current.clamp(lo, hi), current.clamp(lo, hi));
    }
    let mut values: Vec<f64> = if samples <= 1 || b - a < 1e-12 {
        vec![(a + b) / 2.0]
    } else {
        (0..samples).map(|i| a + (b - a) * i as f64 / (samples - 1) as f64).collect()
    };
    let brake = 0.0f64.clamp(a, b);
    if !values.iter().any(|v| (v - brake).abs() < 1e-12) {
        values.push(brake);
    }
    values
}

/// The truncated-VO controller for one robot.
#[derive(Debug, Clone)]
pub struct Controller {
    pub robot: RobotConfig,
    pub config: ControllerConfig,
    /// `d_pref`, metres.
    pub preferred_clearance: f64,
}

impl Controller {
    pub fn footprint(&self) -> Footprint {
        Footprint { length: self.robot.length, width: self.robot.width }
    }

    /// The commands considered from `velocity`: the dynamic window of each axis.
    pub fn candidates(&self, velocity: &Command) -> Vec<Command> {
        let (r, c) = (&self.robot, &self.config);
        let dv = r.max_accel * c.dt;
        let vx = axis_candidates(velocity.vx, dv, -r.max_reverse_speed, r.max_speed, c.samples_v);
        let vy = match r.drive {
            Drive::Differential => vec![0.0],
            Drive::Holonomic => {
                axis_candidates(velocity.vy, dv, -r.max_lateral_speed, r.max_lateral_speed, c.samples_lateral)
            }
        };
        let omega = axis_candidates(
            velocity.omega,
            r.max_yaw_accel * c.dt,
            -r.max_yaw_rate,
            r.max_yaw_rate,
            c.samples_yaw,
        );
        let mut out = Vec::with_capacity(vx.len() * vy.len() * omega.len());
        for &vx in &vx {
            for &vy in &vy {
                for &omega in &omega {
                    out.push(Command { vx, vy, omega });
                }
            }
        }
        out
    }

    /// The command with the hardest braking in the window: each axis's value nearest zero.
    pub fn brake(&self, velocity: &Command) -> Command {
        let (r, c) = (&self.robot, &self.config);
        let toward_zero = |v: f64, step: f64| if v > 0.0 { (v - step).max(0.0) } else { (v + step).min(0.0) };
        Command {
            vx: toward_zero(velocity.vx, r.max_accel * c.dt),
            vy: toward_zero(velocity.vy, r.max_accel * c.dt),
            omega: toward_zero(velocity.omega, r.max_yaw_accel * c.dt),
        }
    }

    /// Whether `u` violates a truncated VO of any footprint corner against any obstacle.
    pub fn violates_vo(&self, pose: &Pose2, u: &Command, obstacles: &[MovingDisc]) -> bool {
        if obstacles.is_empty() {
            return false;
        }
        let at = Placement::new(pose);
        let corners = self.footprint().corners_body().map(|r| {
            let world = at.to_world(r);
            (world, [world[0] - at.x, world[1] - at.y])
        });
        let v = [at.cos * u.vx - at.sin * u.vy, at.sin * u.vx + at.cos * u.vy];
        obstacles.iter().any(|o| {
            let radius = o.radius + self.config.dynamic_margin;
            corners.iter().any(|&(pc, r)| {
                // v^c = R(yaw)[vx, vy]ᵀ + ω × r^c, with r^c already in the world frame.
                let vc = [v[0] - u.omega * r[1], v[1] + u.omega * r[0]];
                let p = [o.position[0] - pc[0], o.position[1] - pc[1]];
                let w = [vc[0] - o.velocity[0], vc[1] - o.velocity[1]];
                in_truncated_vo(p, w, radius, self.config.t_vo)
            })
        })
    }

    /// Rollout of `u` over `T_look`: `None` if the footprint hits the static map or comes within
    /// the dynamic margin of an obstacle (at its predicted or its current position) at a rollout
    /// step; otherwise `(d_stat, d_dyn)`, the minimum clearances of the objective.
    pub fn rollout(&self, s: &Situation, u: &Command) -> Option<(f64, f64)> {
        let footprint = self.footprint();
        let c = &self.config;
        let steps = (c.t_look / c.rollout_step).ceil().max(1.0) as usize;
        let (mut d_stat, mut d_dyn) = (f64::INFINITY, f64::INFINITY);
        let start = Placement::new(&s.pose);
        let mut previous = 0.0;
        for k in 1..=steps {
            let t = (k as f64 * c.rollout_step).min(c.t_look);
            let at = integrate_at(&start, u, t);
            if self.sweep_collides(s, &start, u, &footprint, previous, t) {
                return None;
            }
            previous = t;
            d_stat = d_stat.min(s.clearance.at([at.x, at.y]).unwrap_or(0.0) - c.r_eff);
            for o in s.obstacles {
                let predicted = o.predict(t);
                let gap = footprint
                    .distance_to_point_at(&at, predicted)
                    .min(footprint.distance_to_point_at(&at, o.position))
                    - o.radius;
                if gap < c.dynamic_margin {
                    return None;
                }
                let (dx, dy) = (at.x - predicted[0], at.y - predicted[1]);
                let centre = (dx * dx + dy * dy).sqrt();
                d_dyn = d_dyn.min(centre - o.radius - c.r_eff);
            }
        }
        Some((d_stat, d_dyn))
    }

    /// Whether the footprint moving under `u` touches the static map at any time in `[t0, t1]`.
    ///
    /// No footprint point moves faster than `|v| + |ω|·R` (`R` the circumscribed radius), so
    /// during the interval every point stays within half the interval's motion of where it is at
    /// the middle time. If the footprint at the middle, grown by that much, is clear by the
    /// distance field, the interval is free. Otherwise the interval is halved until the grown
    /// footprint is within `collision_step` of the true one, and that grown footprint is tested
    /// cell by cell: the grown rectangles cover the swept area.
    /// `start` is the placement of `s.pose`.
    pub fn sweep_collides(
        &self,
        s: &Situation,
        start: &Placement,
        u: &Command,
        footprint: &Footprint,
        t0: f64,
        t1: f64,
    ) -> bool {
        let r = footprint.circumscribed_radius();
        let point_speed = (u.vx * u.vx + u.vy * u.vy).sqrt() + u.omega.abs() * r;
        let half_motion = point_speed * (t1 - t0) / 2.0;
        let middle = integrate_at(start, u, (t0 + t1) / 2.0);
        if footprint.clear_by_distance(&middle, s.clearance, half_motion) {
            return false;
        }
        if half_motion <= self.config.collision_step {
            let grown = Footprint {
                length: footprint.length + 2.0 * half_motion,
                width: footprint.width + 2.0 * half_motion,
            };
            return grown.collides_at(&middle, s.occupied, s.clearance);
        }
        let tm = (t0 + t1) / 2.0;
        self.sweep_collides(s, start, u, footprint, t0, tm)
            || self.sweep_collides(s, start, u, footprint, tm, t1)
    }

    /// The paper's objective `J(u)` for a safe command with rollout clearances `d_stat`, `d_dyn`.
    pub fn objective(&self, s: &Situation, u: &Command, d_stat: f64, d_dyn: f64) -> f64 {
        self.motion_cost(s, u) + self.clearance_cost(d_stat, d_dyn)
    }

    /// The terms of `J(u)` that need no rollout: tracking, smoothness, speed reward, turning and
    /// goal alignment. A lower bound of `J(u)`, since the clearance terms are never negative.
    pub fn motion_cost(&self, s: &Situation, u: &Command) -> f64 {
        let c = &self.config;
        let norm = |x: f64, y: f64| (x * x + y * y).sqrt();
        let speed = norm(u.vx, u.vy);
        let tracking = c.w_v * norm(u.vx - s.desired.v[0], u.vy - s.desired.v[1]);
        let smoothness = c.w_curr * norm(u.vx - s.velocity.vx, u.vy - s.velocity.vy);
        let turning = c.w_omega * (u.omega - s.desired.omega).abs();
        let alignment = if speed > 1e-12 {
            let (sn, cs) = s.pose.yaw.sin_cos();
            let v_hat = [(cs * u.vx - sn * u.vy) / speed, (sn * u.vx + cs * u.vy) / speed];
            let g = s.desired.goal_direction;
            c.w_a * speed * (1.0 - (v_hat[0] * g[0] + v_hat[1] * g[1]))
        } else {
            0.0
        };
        tracking + smoothness - c.w_speed * speed + turning + alignment
    }

    /// `J_stat(d_stat) + J_dyn(d_dyn)`: the paper's clearance penalties, never negative.
    pub fn clearance_cost(&self, d_stat: f64, d_dyn: f64) -> f64 {
        let c = &self.config;
        let j_stat =
            if d_stat < self.preferred_clearance { c.w_c / (d_stat.max(0.0) + c.eps_c) } else { 0.0 };
        let j_dyn = if d_dyn < 1.5 * self.preferred_clearance {
            2.0 * c.w_c / (d_dyn.max(0.0) + c.eps_c)
        } else {
            0.0
        };
        j_stat + j_dyn
    }

    /// `v_des` and `ω_des` towards `local_goal`: heading-aligned forward motion, slowing within
    /// `slowdown_distance` of `final_goal`; no translation while the heading error exceeds the
    /// in-place-turning angle. A goal almost straight behind keeps the current turning direction
    /// (`velocity`), so the sign of a ±π error cannot flip the turn every step.
    pub fn desired(
        &self,
        pose: &Pose2,
        velocity: &Command,
        local_goal: [f64; 2],
        final_goal: [f64; 2],
    ) -> Desired {
        let (dx, dy) = (local_goal[0] - pose.x, local_goal[1] - pose.y);
        let distance = dx.hypot(dy);
        let goal_direction = if distance > 1e-9 { [dx / distance, dy / distance] } else { [0.0, 0.0] };
        let mut error = if distance > 1e-9 { wrap_angle(dy.atan2(dx) - pose.yaw) } else { 0.0 };
        let c = &self.config;
        if error.abs() > c.behind_angle && velocity.omega.abs() > 1e-9 {
            error = error.abs() * velocity.omega.signum();
        }
        let to_goal = (final_goal[0] - pose.x).hypot(final_goal[1] - pose.y);
        let speed = self.robot.max_speed * (to_goal / c.slowdown_distance).min(1.0);
        let v = if error.abs() > c.turn_in_place_angle { [0.0, 0.0] } else { [speed, 0.0] };
        let omega = (c.heading_gain * error).clamp(-self.robot.max_yaw_rate, self.robot.max_yaw_rate);
        Desired { v, omega, goal_direction }
    }

    /// Picks the safe candidate of least `J(u)` (the first on ties, candidates in
    /// [`Controller::candidates`] order), or brakes when none is safe. With `recovering` the
    /// cost is `-min(d_stat, d_dyn)` instead: the safe command that gets farthest from static
    /// and dynamic obstacles, for a robot wedged where every command towards the goal is unsafe
    /// (or blocked by a person waiting for it).
    pub fn choose(&self, s: &Situation, recovering: bool) -> Decision {
        let candidates = self.candidates(&s.velocity);
        // Candidates in order of their rollout-free lower bound on `J`: once that bound exceeds
        // the best full `J` found, no later candidate can win, so their rollouts are skipped.
        // Ties on `J` go to the earlier candidate, as without the ordering.
        let mut order: Vec<(f64, usize)> = candidates
            .iter()
            .enumerate()
            .map(|(i, u)| (if recovering { f64::NEG_INFINITY } else { self.motion_cost(s, u) }, i))
            .collect();
        order.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        let mut best: Option<(Decision, usize)> = None;
        for (bound, i) in order {
            if best.as_ref().is_some_and(|(b, _)| bound > b.cost) {
                break;
            }
            let u = candidates[i];
            if self.violates_vo(&s.pose, &u, s.obstacles) {
                continue;
            }
            let Some((d_stat, d_dyn)) = self.rollout(s, &u) else { continue };
            let cost =
                if recovering { -d_stat.min(d_dyn) } else { bound + self.clearance_cost(d_stat, d_dyn) };
            if best.as_ref().is_none_or(|(b, j)| cost < b.cost || (cost == b.cost && i < *j)) {
                best = Some((Decision { command: u, cost, fallback: false }, i));
            }
        }
        best.map(|(d, _)| d).unwrap_or(Decision {
            command: self.brake(&s.velocity),
            cost: f64::INFINITY,
            fallback: true,
        })
    }
}
