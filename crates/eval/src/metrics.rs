//! Navigation metrics as habitat / VLN-CE define them (`../shared/reference/` §5), plus
//! MetaUrban's Cost and SNS. Positions are `[x, y]` in metres; without a map every distance is
//! Euclidean, except the start-to-goal distance, which an episode may give as its geodesic.
//!
//! - **NE**: distance from the agent's last position to the goal (the reference path's last point).
//! - **SR**: the agent stopped and NE < the success distance (strict).
//! - **OS**: some agent position is closer to the goal than the success distance (strict).
//! - **SPL**: `S · l / max(l, p)`, `l` the start-to-goal distance, `p` the agent's path length.
//! - **nDTW**: `exp(−DTW(Q, R) / (|R| · d_th))`, exact DTW with Euclidean ground distance,
//!   `d_th` = 3 m; `Q` drops consecutive repeated positions. **SDTW** = `S · nDTW`.
//! - **Cost**: collision count of the episode. **SNS**: `1 − social violations / steps`, steps =
//!   positions − 1 (at least 1).

use serde::{Deserialize, Serialize};

/// `d_th` of nDTW (VLN-CE's `SUCCESS_DISTANCE`).
pub const NDTW_THRESHOLD: f64 = 3.0;

pub type Point = [f64; 2];

fn dist(a: Point, b: Point) -> f64 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}

/// Sum of the distances between consecutive points.
pub fn path_length(path: &[Point]) -> f64 {
    path.windows(2).map(|w| dist(w[0], w[1])).sum()
}

/// Exact dynamic time warping between `q` and `r` with Euclidean ground distance.
pub fn dtw(q: &[Point], r: &[Point]) -> f64 {
    if q.is_empty() || r.is_empty() {
        return f64::INFINITY;
    }
    let m = r.len();
    let mut prev = vec![f64::INFINITY; m + 1];
    prev[0] = 0.0;
    let mut row = vec![f64::INFINITY; m + 1];
    for &qi in q {
        row[0] = f64::INFINITY;
        for j in 1..=m {
            row[j] = dist(qi, r[j - 1]) + prev[j].min(row[j - 1]).min(prev[j - 1]);
        }
        std::mem::swap(&mut prev, &mut row);
        prev[0] = f64::INFINITY;
    }
    prev[m]
}

/// nDTW of agent path `q` against reference `r`.
pub fn ndtw(q: &[Point], r: &[Point]) -> f64 {
    let mut deduped: Vec<Point> = Vec::with_capacity(q.len());
    for &p in q {
        if deduped.last() != Some(&p) {
            deduped.push(p);
        }
    }
    (-dtw(&deduped, r) / (r.len() as f64 * NDTW_THRESHOLD)).exp()
}

/// `S · l / max(l, p)`.
pub fn spl(success: bool, shortest: f64, path: f64) -> f64 {
    if success { shortest / shortest.max(path) } else { 0.0 }
}

/// One episode's metrics.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeMetrics {
    pub episode_id: String,
    pub ne: f64,
    pub sr: f64,
    pub os: f64,
    pub spl: f64,
    pub ndtw: f64,
    pub sdtw: f64,
    pub path_length: f64,
    pub cost: f64,
    pub sns: f64,
}

/// What the metrics of one episode are computed from.
#[derive(Debug, Clone, PartialEq)]
pub struct Episode<'a> {
    pub episode_id: &'a str,
    pub reference_path: &'a [Point],
    pub agent_path: &'a [Point],
    pub stopped: bool,
    /// The start-to-goal distance `l` of SPL (geodesic when known).
    pub start_distance: f64,
    pub collisions: u64,
    pub social_violations: u64,
    pub success_distance: f64,
}

impl Episode<'_> {
    /// The episode's metrics; both paths must be non-empty.
    pub fn metrics(&self) -> EpisodeMetrics {
        let goal = *self.reference_path.last().expect("a non-empty reference path");
        let last = *self.agent_path.last().expect("a non-empty agent path");
        let ne = dist(last, goal);
        let success = self.stopped && ne < self.success_distance;
        let oracle = self.agent_path.iter().any(|&p| dist(p, goal) < self.success_distance);
        let p = path_length(self.agent_path);
        let n = ndtw(self.agent_path, self.reference_path);
        let steps = self.agent_path.len().saturating_sub(1).max(1) as f64;
        let flag = |b: bool| if b { 1.0 } else { 0.0 };
        EpisodeMetrics {
            episode_id: self.episode_id.to_owned(),
            ne,
            sr: flag(success),
            os: flag(oracle),
            spl: spl(success, self.start_distance, p),
            ndtw: n,
            sdtw: flag(success) * n,
            path_length: p,
            cost: self.collisions as f64,
            sns: 1.0 - (self.social_violations as f64 / steps).min(1.0),
        }
    }
}

/// Means over episodes of every numeric field of `EpisodeMetrics`, by name, and `episodes`.
pub fn aggregate(per_episode: &[EpisodeMetrics]) -> serde_json::Map<String, serde_json::Value> {
    let mut sums: Vec<(String, f64)> = Vec::new();
    for m in per_episode {
        let value = serde_json::to_value(m).expect("metrics serialise");
        for (k, v) in value.as_object().into_iter().flatten() {
            let Some(x) = v.as_f64() else { continue };
            match sums.iter_mut().find(|(name, _)| name == k) {
                Some((_, s)) => *s += x,
                None => sums.push((k.clone(), x)),
            }
        }
    }
    let n = per_episode.len().max(1) as f64;
    let mut out: serde_json::Map<String, serde_json::Value> =
        sums.into_iter().map(|(k, s)| (k, serde_json::json!(s / n))).collect();
    out.insert("episodes".to_owned(), serde_json::json!(per_episode.len()));
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spl_matches_the_specs_vectors() {
        let cases =
            [(true, 10.0, 12.5), (true, 8.0, 8.0), (false, 7.0, 3.0), (true, 6.0, 9.0), (true, 5.0, 4.2)];
        let values: Vec<f64> = cases.iter().map(|&(s, l, p)| spl(s, l, p)).collect();
        let want = [0.8, 1.0, 0.0, 2.0 / 3.0, 1.0];
        for (v, w) in values.iter().zip(want) {
            assert!((v - w).abs() < 1e-9, "{v} vs {w}");
        }
        assert!((values.iter().sum::<f64>() / 5.0 - 0.693333).abs() < 1e-6);
        let path = [[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [2.0, 1.0], [2.0, 3.0]];
        assert_eq!(path_length(&path), 5.0);
        assert!((spl(true, 3.2, path_length(&path)) - 0.64).abs() < 1e-12);
    }

    #[test]
    fn ndtw_matches_the_specs_vectors() {
        let r1 = [[0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [3.0, 0.0]];
        let q1 = [[0.0, 0.0], [1.0, 1.0], [2.0, 1.0], [3.0, 0.0]];
        assert!((dtw(&q1, &r1) - 2.0).abs() < 1e-12);
        assert!((ndtw(&q1, &r1) - 0.846482).abs() < 1e-6);
        let r2 = [[0.0, 0.0], [0.0, 2.0], [0.0, 4.0], [2.0, 4.0], [4.0, 4.0]];
        let q2 = [[0.0, 0.0], [0.5, 1.5], [1.0, 3.0], [1.5, 4.5], [3.0, 5.0], [4.5, 4.5]];
        assert!((dtw(&q2, &r2) - 4.949747).abs() < 1e-6);
        assert!((ndtw(&q2, &r2) - 0.718936).abs() < 1e-6);
        // Repeated positions (the agent standing still) do not change nDTW.
        let q2_still: Vec<Point> = q2.iter().flat_map(|&p| [p, p]).collect();
        assert_eq!(ndtw(&q2_still, &r2), ndtw(&q2, &r2));
        let e = Episode {
            episode_id: "NDTW2",
            reference_path: &r2,
            agent_path: &q2,
            stopped: true,
            start_distance: 8.0,
            collisions: 0,
            social_violations: 0,
            success_distance: 3.0,
        };
        let m = e.metrics();
        assert_eq!(m.sr, 1.0);
        assert!((m.sdtw - 0.718936).abs() < 1e-6);
    }

    #[test]
    fn dtw_equals_brute_force_over_all_warping_paths() {
        // All monotone warping paths of a 3 × 3 grid, enumerated.
        fn best(q: &[Point], r: &[Point], i: usize, j: usize) -> f64 {
            let c = dist(q[i], r[j]);
            if i == 0 && j == 0 {
                return c;
            }
            let mut m = f64::INFINITY;
            if i > 0 {
                m = m.min(best(q, r, i - 1, j));
            }
            if j > 0 {
                m = m.min(best(q, r, i, j - 1));
            }
            if i > 0 && j > 0 {
                m = m.min(best(q, r, i - 1, j - 1));
            }
            c + m
        }
        let q = [[0.0, 0.3], [1.2, 0.1], [2.0, 1.7], [2.5, 2.5]];
        let r = [[0.0, 0.0], [1.0, 1.0], [3.0, 2.0]];
        assert!((dtw(&q, &r) - best(&q, &r, 3, 2)).abs() < 1e-12);
    }

    #[test]
    fn success_needs_the_stop_and_oracle_success_does_not() {
        let r = [[0.0, 0.0], [10.0, 0.0]];
        let q = [[0.0, 0.0], [8.0, 0.0], [9.0, 0.0], [4.0, 0.0]];
        let mut e = Episode {
            episode_id: "e",
            reference_path: &r,
            agent_path: &q,
            stopped: true,
            start_distance: 10.0,
            collisions: 2,
            social_violations: 1,
            success_distance: 3.0,
        };
        let m = e.metrics();
        assert_eq!((m.ne, m.sr, m.os), (6.0, 0.0, 1.0));
        assert_eq!((m.cost, m.sns), (2.0, 1.0 - 1.0 / 3.0));
        let near = [[0.0, 0.0], [8.0, 0.0]];
        e.agent_path = &near;
        e.stopped = false;
        assert_eq!(e.metrics().sr, 0.0, "no stop, no success");
        e.stopped = true;
        assert_eq!(e.metrics().sr, 1.0);
        // Exactly at the success distance is a failure (strict).
        let edge = [[0.0, 0.0], [7.0, 0.0]];
        e.agent_path = &edge;
        assert_eq!(e.metrics().sr, 0.0);
    }
}
