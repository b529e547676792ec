//! A plan in the terms of the peers' robot clients: VLN-CE's discrete actions (StreamVLN) and a
//! dense 2-D path from the robot (InternNav).

use data::wrap_angle;

/// VLN-CE's discrete actions, as StreamVLN's and InternNav's clients execute them.
pub const STOP: u8 = 0;
pub const FORWARD: u8 = 1;
pub const LEFT: u8 = 2;
pub const RIGHT: u8 = 3;

/// The sizes of the discrete actions: 0.25 m forward, 15° turns (VLN-CE's).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ActionSizes {
    pub forward: f64,
    pub turn: f64,
}

impl Default for ActionSizes {
    fn default() -> Self {
        Self { forward: 0.25, turn: 15f64.to_radians() }
    }
}

/// Actions per reply: StreamVLN's model emits about four per inference.
pub const ACTIONS_PER_REPLY: usize = 4;

/// Up to `limit` discrete actions that follow `waypoints` (`[x, y, yaw]`, robot frame): a
/// simulated agent turns towards the next waypoint while it lies more than half a turn off its
/// heading, steps forward otherwise, and moves to the next waypoint within half a step of it.
/// A stop is `[STOP]`; a plan that needs no motion is `[STOP]` too (the clients' no-op).
pub fn discrete_actions(waypoints: &[[f32; 3]], stop: bool, sizes: ActionSizes, limit: usize) -> Vec<u8> {
    if stop {
        return vec![STOP];
    }
    let (mut x, mut y, mut yaw) = (0.0f64, 0.0f64, 0.0f64);
    let mut actions = Vec::new();
    'waypoints: for w in waypoints {
        let (wx, wy) = (f64::from(w[0]), f64::from(w[1]));
        while actions.len() < limit {
            let (dx, dy) = (wx - x, wy - y);
            if dx.hypot(dy) < sizes.forward / 2.0 {
                continue 'waypoints;
            }
            let off = wrap_angle(dy.atan2(dx) - yaw);
            if off > sizes.turn / 2.0 {
                actions.push(LEFT);
                yaw += sizes.turn;
            } else if off < -sizes.turn / 2.0 {
                actions.push(RIGHT);
                yaw -= sizes.turn;
            } else {
                actions.push(FORWARD);
                x += sizes.forward * yaw.cos();
                y += sizes.forward * yaw.sin();
            }
        }
        break;
    }
    if actions.is_empty() { vec![STOP] } else { actions }
}

/// `points` points `[x, y]` evenly spaced by arc length along the path from the robot (the
/// origin) through `waypoints`, the origin first: InternNav's trajectory reply (33 points).
pub fn dense_path(waypoints: &[[f32; 3]], points: usize) -> Vec<[f64; 2]> {
    let mut vertices = vec![[0.0, 0.0]];
    vertices.extend(waypoints.iter().map(|w| [f64::from(w[0]), f64::from(w[1])]));
    let lengths: Vec<f64> =
        vertices.windows(2).map(|s| (s[1][0] - s[0][0]).hypot(s[1][1] - s[0][1])).collect();
    let total: f64 = lengths.iter().sum();
    let mut out = Vec::with_capacity(points);
    let (mut segment, mut start) = (0, 0.0);
    for k in 0..points {
        let s = if points > 1 { total * k as f64 / (points - 1) as f64 } else { 0.0 };
        while segment + 1 < lengths.len() && s > start + lengths[segment] {
            start += lengths[segment];
            segment += 1;
        }
        let Some(&length) = lengths.get(segment) else {
            out.push([0.0, 0.0]);
            continue;
        };
        let t = if length > 0.0 { ((s - start) / length).clamp(0.0, 1.0) } else { 0.0 };
        let [a, b] = [vertices[segment], vertices[segment + 1]];
        out.push([a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])]);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(actions: &[u8], sizes: ActionSizes) -> (f64, f64, f64) {
        let (mut x, mut y, mut yaw) = (0.0f64, 0.0f64, 0.0f64);
        for &a in actions {
            match a {
                FORWARD => {
                    x += sizes.forward * yaw.cos();
                    y += sizes.forward * yaw.sin();
                }
                LEFT => yaw += sizes.turn,
                RIGHT => yaw -= sizes.turn,
                _ => {}
            }
        }
        (x, y, yaw)
    }

    #[test]
    fn straight_plans_are_forward_steps_and_side_plans_turn_first() {
        let sizes = ActionSizes::default();
        let ahead: Vec<[f32; 3]> = (1..=8).map(|k| [0.25 * k as f32, 0.0, 0.0]).collect();
        assert_eq!(discrete_actions(&ahead, false, sizes, 4), [FORWARD; 4]);
        let left = [[0.0, 1.0, 1.57f32]];
        assert_eq!(discrete_actions(&left, false, sizes, 4), [LEFT; 4]);
        let right = [[0.0, -1.0, -1.57f32]];
        assert_eq!(
            discrete_actions(&right, false, sizes, 8),
            [RIGHT, RIGHT, RIGHT, RIGHT, RIGHT, RIGHT, FORWARD, FORWARD]
        );
        assert_eq!(discrete_actions(&ahead, true, sizes, 4), [STOP]);
        assert_eq!(discrete_actions(&[[0.05, 0.0, 0.0]], false, sizes, 4), [STOP]);
    }

    #[test]
    fn the_actions_bring_the_agent_within_half_a_step_of_the_plans_end() {
        let sizes = ActionSizes::default();
        // A curve to the left, 2 m long.
        let plan: Vec<[f32; 3]> = (1..=8)
            .map(|k| {
                let a = 0.125 * k as f64;
                [(2.0 * a.sin()) as f32, (2.0 * (1.0 - a.cos())) as f32, a as f32]
            })
            .collect();
        let actions = discrete_actions(&plan, false, sizes, 100);
        let (x, y, _) = run(&actions, sizes);
        let [ex, ey, _] = plan[7];
        assert!(
            (x - f64::from(ex)).hypot(y - f64::from(ey)) < 0.2,
            "ends at ({x}, {y}) for ({ex}, {ey}): {actions:?}"
        );
    }

    #[test]
    fn the_dense_path_is_evenly_spaced_along_the_waypoints() {
        let plan = [[1.0, 0.0, 0.0], [1.0, 1.0, 1.57f32]];
        let path = dense_path(&plan, 5);
        let expected = [[0.0, 0.0], [0.5, 0.0], [1.0, 0.0], [1.0, 0.5], [1.0, 1.0]];
        for (p, e) in path.iter().zip(expected) {
            assert!((p[0] - e[0]).abs() < 1e-9 && (p[1] - e[1]).abs() < 1e-9, "{path:?}");
        }
        assert_eq!(dense_path(&[[0.0, 0.0, 0.0]], 3), [[0.0, 0.0]; 3]);
        assert_eq!(dense_path(&plan, 33).len(), 33);
    }
}
