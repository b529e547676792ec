//! History compression (paper §3.1, after NaVid / NavFoM): the history is sampled down to a fixed
//! number of frames, recent frames more likely, and each kept frame's merged visual tokens are
//! average-pooled `p × p`.
//!
//! **The sampling distribution.** With `T` history frames (the current frame excluded) and
//! `age = T − i` for frame `i` (1 = the newest history frame), frame `i` has weight
//! `w(age) = ε + (1 − ε) · exp(−k · (age − 1) / T)` (`k` = `history.decay`, `ε` =
//! `history.floor`). `K` frames are drawn without replacement with probability proportional to
//! their weights (Efraimidis–Spirakis: the `K` largest keys `ln(u_i) / w_i`, `u_i` uniform from a
//! generator seeded by `seed`), so the first draw picks frame `i` with probability
//! `w_i / Σ w`. While `T ≤ K` every frame is kept. The same seed gives the same frames.

use data::rng::Rng;

/// The sampling weight of a history frame `age` steps old (`1 ≤ age ≤ total`).
pub fn history_weight(age: usize, total: usize, decay: f64, floor: f64) -> f64 {
    let x = (age as f64 - 1.0) / total.max(1) as f64;
    floor + (1.0 - floor) * (-decay * x).exp()
}

/// Indices (ascending, i.e. oldest first) of the `keep` history frames drawn from `total`.
pub fn sample_history(total: usize, keep: usize, decay: f64, floor: f64, seed: u64) -> Vec<usize> {
    if total <= keep {
        return (0..total).collect();
    }
    let mut rng = Rng::new(seed);
    let mut keys: Vec<(f64, usize)> = (0..total)
        .map(|i| {
            let w = history_weight(total - i, total, decay, floor);
            (rng.unit().max(f64::MIN_POSITIVE).ln() / w, i)
        })
        .collect();
    keys.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
    let mut chosen: Vec<usize> = keys[..keep].iter().map(|&(_, i)| i).collect();
    chosen.sort_unstable();
    chosen
}

/// The `p × p` average pooling of a row-major `gh × gw` token grid as a matrix
/// `[ceil(gh/p) · ceil(gw/p), gh · gw]` (row-major values): each output token is the mean of the
/// tokens its window covers (a window at the edge covers fewer). Returns the matrix and the pooled
/// grid `[oh, ow]`.
pub fn pool_matrix(gh: usize, gw: usize, p: usize) -> (Vec<f32>, [usize; 2]) {
    let (oh, ow) = (gh.div_ceil(p), gw.div_ceil(p));
    let mut m = vec![0.0f32; oh * ow * gh * gw];
    for oy in 0..oh {
        for ox in 0..ow {
            let ys = oy * p..((oy + 1) * p).min(gh);
            let xs = ox * p..((ox + 1) * p).min(gw);
            let share = 1.0 / (ys.len() * xs.len()) as f32;
            let row = (oy * ow + ox) * gh * gw;
            for y in ys {
                for x in xs.clone() {
                    m[row + y * gw + x] = share;
                }
            }
        }
    }
    (m, [oh, ow])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn short_histories_are_kept_whole_and_draws_are_deterministic() {
        assert_eq!(sample_history(3, 8, 3.0, 0.1, 1), vec![0, 1, 2]);
        let a = sample_history(40, 8, 3.0, 0.1, 5);
        assert_eq!(a, sample_history(40, 8, 3.0, 0.1, 5));
        assert_eq!(a.len(), 8);
        assert!(a.windows(2).all(|w| w[0] < w[1]), "ascending and distinct: {a:?}");
        assert_ne!(a, sample_history(40, 8, 3.0, 0.1, 6));
    }

    #[test]
    fn the_first_draw_follows_the_weights() {
        // keep = 1: frame i must be chosen with probability w_i / Σ w.
        let (total, draws) = (6, 30_000);
        let mut seen = [0usize; 6];
        for seed in 0..draws {
            seen[sample_history(total, 1, 2.0, 0.2, seed as u64)[0]] += 1;
        }
        let weights: Vec<f64> = (0..total).map(|i| history_weight(total - i, total, 2.0, 0.2)).collect();
        let sum: f64 = weights.iter().sum();
        for i in 0..total {
            let want = weights[i] / sum;
            let got = seen[i] as f64 / draws as f64;
            assert!((got - want).abs() < 0.012, "frame {i}: {got} vs {want}");
        }
        assert!(seen.windows(2).all(|w| w[0] < w[1]), "recent frames are more likely: {seen:?}");
    }

    #[test]
    fn pooling_averages_each_window_including_partial_edges() {
        // 3 × 3 grid, p = 2 → 2 × 2; the corner window covers one token.
        let (m, grid) = pool_matrix(3, 3, 2);
        assert_eq!(grid, [2, 2]);
        let values: Vec<f32> = (0..9).map(|v| v as f32).collect();
        let pooled: Vec<f32> = (0..4).map(|o| (0..9).map(|i| m[o * 9 + i] * values[i]).sum()).collect();
        assert_eq!(pooled, vec![(0.0 + 1.0 + 3.0 + 4.0) / 4.0, (2.0 + 5.0) / 2.0, (6.0 + 7.0) / 2.0, 8.0]);
    }
}
