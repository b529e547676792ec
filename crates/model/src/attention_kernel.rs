//! Scaled dot-product attention on `f32` slices, forward and backward: one problem per (batch,
//! head), problems in parallel, each problem's `[Sq, Sk]` scores in a scratch buffer and its
//! products through gemm (`occ_vqvae::matmul`).
//!
//! Per problem, with `q [Sq, d]`, `k [Sk, d]`, `v [Sk, e]` and an additive bias `[Sq, Sk]` (0 or
//! −∞ in masks; any finite value works): `s = scale · q kᵀ + bias`, `p = softmax(s)` by row,
//! `o = p v`. The forward keeps each row's log-sum-exp `lse = max s + ln Σ e^(s − max s)`; the
//! backward recomputes `p = e^(s − lse)` from it and gives
//! `dv = pᵀ do`, `ds = p ∘ (do vᵀ − rowsum(do ∘ o))`, `dq = scale · ds k`, `dk = scale · dsᵀ q`.
//! A row whose bias is −∞ everywhere attends to nothing: its output is 0 and it passes no
//! gradient (where the composed softmax would give NaN).

use multiversion::multiversion;
use occ_vqvae::matmul::matmul;
use occ_vqvae::vector_math::exp;
use rayon::prelude::*;

/// The sizes of a batch of attention problems.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AttentionShape {
    pub batch: usize,
    pub heads: usize,
    pub queries: usize,
    pub keys: usize,
    /// Width of queries and keys.
    pub depth: usize,
    /// Width of values.
    pub value_depth: usize,
    /// The bias's batch and head sizes (each 1, broadcast, or equal to `batch` / `heads`); `None`
    /// without a bias.
    pub bias: Option<[usize; 2]>,
    pub scale: f32,
}

impl AttentionShape {
    fn problems(&self) -> usize {
        self.batch * self.heads
    }

    /// The `[Sq, Sk]` bias of problem `p`, if any.
    fn bias_of<'a>(&self, bias: Option<&'a [f32]>, p: usize) -> Option<&'a [f32]> {
        let [bb, bh] = self.bias?;
        let (b, h) = (p / self.heads, p % self.heads);
        let index = (if bb == 1 { 0 } else { b }) * bh + if bh == 1 { 0 } else { h };
        let len = self.queries * self.keys;
        bias.map(|values| &values[index * len..(index + 1) * len])
    }
}

/// One problem's inputs.
struct Problem<'a> {
    q: &'a [f32],
    k: &'a [f32],
    v: &'a [f32],
    bias: Option<&'a [f32]>,
}

fn problem<'a>(
    shape: &AttentionShape,
    p: usize,
    q: &'a [f32],
    k: &'a [f32],
    v: &'a [f32],
    bias: Option<&'a [f32]>,
) -> Problem<'a> {
    let (sq, sk, d, e) = (shape.queries, shape.keys, shape.depth, shape.value_depth);
    Problem {
        q: &q[p * sq * d..(p + 1) * sq * d],
        k: &k[p * sk * d..(p + 1) * sk * d],
        v: &v[p * sk * e..(p + 1) * sk * e],
        bias: shape.bias_of(bias, p),
    }
}

/// Lanes of the partial sums below.
const LANES: usize = 16;

/// `Σ x` in `LANES` partial sums (which vectorises, where one running sum does not).
#[inline(always)]
fn sum(x: &[f32]) -> f32 {
    let mut lanes = [0.0f32; LANES];
    let chunks = x.chunks_exact(LANES);
    let tail: f32 = chunks.remainder().iter().sum();
    for chunk in chunks {
        lanes.iter_mut().zip(chunk).for_each(|(l, v)| *l += v);
    }
    lanes.iter().sum::<f32>() + tail
}

/// `max x` (−∞ when empty), in `LANES` partial maxima.
#[inline(always)]
fn max(x: &[f32]) -> f32 {
    let mut lanes = [f32::NEG_INFINITY; LANES];
    let chunks = x.chunks_exact(LANES);
    let tail = chunks.remainder().iter().copied().fold(f32::NEG_INFINITY, f32::max);
    for chunk in chunks {
        lanes.iter_mut().zip(chunk).for_each(|(l, &v)| *l = l.max(v));
    }
    lanes.iter().copied().fold(tail, f32::max)
}

/// The scores `s = scale · q kᵀ + bias` `[Sq, Sk]` into `scores`.
fn scores(shape: &AttentionShape, pr: &Problem, scores: &mut [f32]) {
    let (sq, sk, d) = (shape.queries, shape.keys, shape.depth);
    if d == 0 {
        scores.fill(0.0);
    } else {
        matmul([sq, sk, d], scores, sk, false, pr.q, [d, 1], pr.k, [1, d]);
    }
    scale_and_bias(shape.scale, pr.bias, scores);
}

#[multiversion(targets("x86_64+avx512f+avx512bw+avx512vl+avx2+fma", "x86_64+avx2+fma"))]
fn scale_and_bias(scale: f32, bias: Option<&[f32]>, scores: &mut [f32]) {
    match bias {
        Some(bias) => scores.iter_mut().zip(bias).for_each(|(s, b)| *s = *s * scale + b),
        None => scores.iter_mut().for_each(|s| *s *= scale),
    }
}

/// `(o [B·H·Sq·e], lse [B·H·Sq])` of `q [B, H, Sq, d]`, `k [B, H, Sk, d]`, `v [B, H, Sk, e]` and
/// `bias [Bb, Hb, Sq, Sk]`, all row-major.
pub fn forward(
    shape: &AttentionShape,
    q: &[f32],
    k: &[f32],
    v: &[f32],
    bias: Option<&[f32]>,
) -> (Vec<f32>, Vec<f32>) {
    let (sq, e) = (shape.queries, shape.value_depth);
    let mut out = vec![0.0f32; shape.problems() * sq * e];
    let mut lse = vec![0.0f32; shape.problems() * sq];
    if shape.keys == 0 || sq == 0 || e == 0 {
        lse.fill(f32::NEG_INFINITY);
        return (out, lse);
    }
    out.par_chunks_mut(sq * e).zip(lse.par_chunks_mut(sq)).enumerate().for_each(|(p, (out, lse))| {
        let pr = problem(shape, p, q, k, v, bias);
        let mut p = vec![0.0f32; sq * shape.keys];
        scores(shape, &pr, &mut p);
        softmax_rows(shape.keys, &mut p, lse);
        matmul([sq, e, shape.keys], out, e, false, &p, [shape.keys, 1], pr.v, [e, 1]);
    });
    (out, lse)
}

/// Each row of `scores` (`keys` long) replaced by its softmax, its log-sum-exp into `lse`; a row
/// of −∞ becomes zeros with `lse` −∞.
#[multiversion(targets("x86_64+avx512f+avx512bw+avx512vl+avx2+fma", "x86_64+avx2+fma"))]
fn softmax_rows(keys: usize, scores: &mut [f32], lse: &mut [f32]) {
    for (row, lse) in scores.chunks_exact_mut(keys).zip(lse) {
        let max = max(row);
        if max == f32::NEG_INFINITY {
            row.fill(0.0);
            *lse = f32::NEG_INFINITY;
            continue;
        }
        row.iter_mut().for_each(|s| *s = exp(*s - max));
        let total = sum(row);
        let inverse = 1.0 / total;
        row.iter_mut().for_each(|s| *s *= inverse);
        *lse = max + total.ln();
    }
}

/// `p = e^(s − lse)` by row (0 where `lse` is −∞), in place over the scores.
#[multiversion(targets("x86_64+avx512f+avx512bw+avx512vl+avx2+fma", "x86_64+avx2+fma"))]
fn probabilities(keys: usize, scores: &mut [f32], lse: &[f32]) {
    for (row, &lse) in scores.chunks_exact_mut(keys).zip(lse) {
        if lse == f32::NEG_INFINITY {
            row.fill(0.0);
        } else {
            row.iter_mut().for_each(|s| *s = exp(*s - lse));
        }
    }
}

/// `ds = scale · p ∘ (dp − rowsum)` by row, in place over `dp`.
#[multiversion(targets("x86_64+avx512f+avx512bw+avx512vl+avx2+fma", "x86_64+avx2+fma"))]
fn score_gradient(keys: usize, scale: f32, p: &[f32], dp: &mut [f32], rowsums: &[f32]) {
    for ((dp, p), &rowsum) in dp.chunks_exact_mut(keys).zip(p.chunks_exact(keys)).zip(rowsums) {
        dp.iter_mut().zip(p).for_each(|(g, p)| *g = scale * p * (*g - rowsum));
    }
}

/// The inputs `(q, k, v, bias)` of [`forward`], as [`backward`] takes them.
pub type Operands<'a> = (&'a [f32], &'a [f32], &'a [f32], Option<&'a [f32]>);

/// `(dq, dk, dv)` of the forward's inputs, from its output `o`, its `lse` and the output's
/// gradient `dout`.
pub fn backward(
    shape: &AttentionShape,
    (q, k, v, bias): Operands,
    o: &[f32],
    lse: &[f32],
    dout: &[f32],
) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    let (sq, sk, d, e) = (shape.queries, shape.keys, shape.depth, shape.value_depth);
    let problems = shape.problems();
    let mut dq = vec![0.0f32; problems * sq * d];
    let mut dk = vec![0.0f32; problems * sk * d];
    let mut dv = vec![0.0f32; problems * sk * e];
    if sq == 0 || sk == 0 || e == 0 {
        return (dq, dk, dv);
    }
    dq.par_chunks_mut(sq * d)
        .zip(dk.par_chunks_mut(sk * d))
        .zip(dv.par_chunks_mut(sk * e))
        .enumerate()
        .for_each(|(p, ((dq, dk), dv))| {
            let pr = problem(shape, p, q, k, v, bias);
            let (o, dout) = (&o[p * sq * e..(p + 1) * sq * e], &dout[p * sq * e..(p + 1) * sq * e]);
            let rowsums: Vec<f32> = o
                .chunks_exact(e)
                .zip(dout.chunks_exact(e))
                .map(|(o, g)| o.iter().zip(g).map(|(a, b)| a * b).sum())
                .collect();
            let mut probs = vec![0.0f32; sq * sk];
            scores(shape, &pr, &mut probs);
            probabilities(sk, &mut probs, &lse[p * sq..(p + 1) * sq]);
            // dv = pᵀ do; dp = do vᵀ.
            matmul([sk, e, sq], dv, e, false, &probs, [1, sk], dout, [e, 1]);
            let mut ds = vec![0.0f32; sq * sk];
            matmul([sq, sk, e], &mut ds, sk, false, dout, [e, 1], pr.v, [1, e]);
            score_gradient(sk, shape.scale, &probs, &mut ds, &rowsums);
            if d > 0 {
                // dq = ds k; dk = dsᵀ q.
                matmul([sq, d, sk], dq, d, false, &ds, [sk, 1], pr.k, [d, 1]);
                matmul([sk, d, sq], dk, d, false, &ds, [1, sk], pr.q, [d, 1]);
            }
        });
    (dq, dk, dv)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A deterministic pseudo-random vector in `[-1, 1)`.
    fn values(n: usize, seed: u64) -> Vec<f32> {
        let mut state = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
        (0..n)
            .map(|_| {
                state ^= state << 13;
                state ^= state >> 7;
                state ^= state << 17;
                (state >> 40) as f32 / (1u64 << 23) as f32 - 1.0
            })
            .collect()
    }

    fn shape(bias: Option<[usize; 2]>) -> AttentionShape {
        AttentionShape { batch: 2, heads: 3, queries: 4, keys: 5, depth: 3, value_depth: 2, bias, scale: 0.7 }
    }

    /// The attention of problem `p` in `f64` by its definition.
    fn reference(
        s: &AttentionShape,
        p: usize,
        q: &[f32],
        k: &[f32],
        v: &[f32],
        bias: Option<&[f32]>,
    ) -> Vec<f64> {
        let pr = problem(s, p, q, k, v, bias);
        let mut out = Vec::new();
        for i in 0..s.queries {
            let scores: Vec<f64> = (0..s.keys)
                .map(|j| {
                    let dot: f64 = (0..s.depth)
                        .map(|c| f64::from(pr.q[i * s.depth + c]) * f64::from(pr.k[j * s.depth + c]))
                        .sum();
                    dot * f64::from(s.scale) + pr.bias.map_or(0.0, |b| f64::from(b[i * s.keys + j]))
                })
                .collect();
            let max = scores.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            let weights: Vec<f64> =
                scores.iter().map(|x| if max.is_finite() { (x - max).exp() } else { 0.0 }).collect();
            let total: f64 = weights.iter().sum();
            for c in 0..s.value_depth {
                let o: f64 = (0..s.keys).map(|j| weights[j] * f64::from(pr.v[j * s.value_depth + c])).sum();
                out.push(if total > 0.0 { o / total } else { 0.0 });
            }
        }
        out
    }

    /// A mask bias `[1, 1, Sq, Sk]`: causal with an offset, and row 0 fully masked.
    fn mask(s: &AttentionShape) -> Vec<f32> {
        (0..s.queries * s.keys)
            .map(|x| {
                let (i, j) = (x / s.keys, x % s.keys);
                if i == 0 || j > i + 1 { f32::NEG_INFINITY } else { 0.0 }
            })
            .collect()
    }

    #[test]
    fn the_forward_equals_the_definition_with_and_without_a_bias() {
        for (bias_shape, bias) in [
            (None, None),
            (Some([1, 1]), Some(mask(&shape(Some([1, 1]))))),
            (Some([2, 3]), Some(values(2 * 3 * 20, 9))),
        ] {
            let s = shape(bias_shape);
            let (q, k, v) = (values(2 * 3 * 4 * 3, 1), values(2 * 3 * 5 * 3, 2), values(2 * 3 * 5 * 2, 3));
            let (out, _) = forward(&s, &q, &k, &v, bias.as_deref());
            for p in 0..6 {
                let want = reference(&s, p, &q, &k, &v, bias.as_deref());
                for (got, want) in out[p * 8..(p + 1) * 8].iter().zip(&want) {
                    assert!((f64::from(*got) - want).abs() < 1e-5, "problem {p}: {got} vs {want}");
                }
            }
        }
    }

    /// `Σ dout · attention(q, k, v)` in `f64`: the scalar whose gradient `backward` gives.
    fn objective(
        s: &AttentionShape,
        q: &[f32],
        k: &[f32],
        v: &[f32],
        bias: Option<&[f32]>,
        dout: &[f32],
    ) -> f64 {
        (0..s.problems())
            .flat_map(|p| reference(s, p, q, k, v, bias))
            .zip(dout)
            .map(|(o, g)| o * f64::from(*g))
            .sum()
    }

    #[test]
    fn the_backward_matches_central_differences() {
        let s = shape(Some([1, 1]));
        let bias = mask(&s);
        let (q, k, v) = (values(72, 4), values(90, 5), values(60, 6));
        let dout = values(48, 7);
        let (o, lse) = forward(&s, &q, &k, &v, Some(&bias));
        let (dq, dk, dv) = backward(&s, (&q, &k, &v, Some(&bias)), &o, &lse, &dout);
        let h = 1e-3f32;
        let check = |name: &str, grad: &[f32], which: usize| {
            for (x, &g) in grad.iter().enumerate() {
                let mut inputs = [q.clone(), k.clone(), v.clone()];
                inputs[which][x] += h;
                let up = objective(&s, &inputs[0], &inputs[1], &inputs[2], Some(&bias), &dout);
                inputs[which][x] -= 2.0 * h;
                let down = objective(&s, &inputs[0], &inputs[1], &inputs[2], Some(&bias), &dout);
                let numeric = (up - down) / (2.0 * f64::from(h));
                assert!((f64::from(g) - numeric).abs() < 2e-3, "{name}[{x}]: {g} vs {numeric}");
            }
        };
        check("dq", &dq, 0);
        check("dk", &dk, 1);
        check("dv", &dv, 2);
        // The fully masked query row 0 passes no gradient.
        assert!(dq[..3].iter().all(|&g| g == 0.0));
    }
}
