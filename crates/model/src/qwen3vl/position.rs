//! Multimodal position ids, as transformers' `Qwen3VLModel.get_rope_index` computes them.
//!
//! Each row is split into runs of text, image and video tokens. A text run of length `n` gets
//! `p, p+1, …, p+n−1` on all three axes. A visual run takes the next grid of its kind (videos
//! are split into one grid per temporal patch) at the LLM's resolution `(t, h/m, w/m)` and gets
//! `(p + t_i, p + h_i, p + w_i)` over that grid, row-major. After every run `p` becomes the
//! largest id so far plus one. `delta = max + 1 − len` continues the positions while decoding.

use super::error::InputError;

/// Token kinds of the run-splitting.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kind {
    Text,
    Image,
    Video,
}

/// Position ids `[3][B][S]` and the decoding offset of each row.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RopeIndex {
    pub positions: [Vec<Vec<i64>>; 3],
    pub deltas: Vec<i64>,
}

/// What identifies visual tokens and how coarse the LLM's grid is.
#[derive(Debug, Clone, Copy)]
pub struct VisualTokens {
    pub image_token_id: u32,
    pub video_token_id: u32,
    pub spatial_merge_size: usize,
}

/// Computes the position ids of `ids` (`[B][S]`) with images and videos described by their
/// grids `[t, h, w]` (in patches), consumed in order over the rows.
pub fn rope_index(
    ids: &[Vec<u32>],
    image_grids: &[[usize; 3]],
    video_grids: &[[usize; 3]],
    tokens: VisualTokens,
) -> Result<RopeIndex, InputError> {
    let m = tokens.spatial_merge_size;
    let frames: Vec<[usize; 3]> =
        video_grids.iter().flat_map(|&[t, h, w]| std::iter::repeat_n([1, h, w], t)).collect();
    let (mut images, mut videos) = (image_grids.iter(), frames.iter());
    let mut positions: [Vec<Vec<i64>>; 3] = Default::default();
    let mut deltas = Vec::with_capacity(ids.len());
    for (row, row_ids) in ids.iter().enumerate() {
        let kind = |id: u32| match id {
            i if i == tokens.image_token_id => Kind::Image,
            i if i == tokens.video_token_id => Kind::Video,
            _ => Kind::Text,
        };
        let mut axes: [Vec<i64>; 3] = Default::default();
        let mut next = 0i64;
        let mut start = 0;
        while start < row_ids.len() {
            let k = kind(row_ids[start]);
            let end = (start..row_ids.len()).find(|&j| kind(row_ids[j]) != k).unwrap_or(row_ids.len());
            let len = end - start;
            if k == Kind::Text {
                for axis in &mut axes {
                    axis.extend((0..len as i64).map(|i| next + i));
                }
                next += len as i64;
            } else {
                let (name, grid) = match k {
                    Kind::Image => ("image", images.next()),
                    _ => ("video frame", videos.next()),
                };
                let &[t, h, w] = grid.ok_or_else(|| {
                    InputError::tokens(format!("row {row}: more {name} token runs than {name} grids"))
                })?;
                let (gh, gw) = (h / m, w / m);
                if len != t * gh * gw {
                    return Err(InputError::tokens(format!(
                        "row {row}: a run of {len} {name} tokens at position {start}, but its grid [{t}, {h}, {w}] \
                         gives {} tokens",
                        t * gh * gw
                    )));
                }
                for ti in 0..t {
                    for hi in 0..gh {
                        for wi in 0..gw {
                            axes[0].push(next + ti as i64);
                            axes[1].push(next + hi as i64);
                            axes[2].push(next + wi as i64);
                        }
                    }
                }
                next = axes.iter().flat_map(|a| a.iter().copied()).max().unwrap_or(0) + 1;
            }
            start = end;
        }
        deltas.push(next - row_ids.len() as i64);
        for (all, axis) in positions.iter_mut().zip(axes) {
            all.push(axis);
        }
    }
    let unused = images.count() + videos.count();
    if unused > 0 {
        return Err(InputError::tokens(format!("{unused} image or video grids have no tokens in the input")));
    }
    Ok(RopeIndex { positions, deltas })
}

/// Positions `[3][B][S]` for `len` tokens after `past` cached ones: `past + i + delta` on every
/// axis.
pub fn continuation(past: usize, len: usize, deltas: &[i64]) -> [Vec<Vec<i64>>; 3] {
    let rows: Vec<Vec<i64>> =
        deltas.iter().map(|&d| (0..len).map(|i| (past + i) as i64 + d).collect()).collect();
    [rows.clone(), rows.clone(), rows]
}

#[cfg(test)]
mod tests {
    use super::*;

    const TOKENS: VisualTokens = VisualTokens { image_token_id: 9, video_token_id: 8, spatial_merge_size: 2 };

    #[test]
    fn the_specs_worked_example() {
        // [a, b, <vs>, IMG×6, <ve>, c], image grid (1, 4, 6) → LLM grid 1 × 2 × 3.
        let ids = vec![vec![1, 2, 3, 9, 9, 9, 9, 9, 9, 4, 5]];
        let r = rope_index(&ids, &[[1, 4, 6]], &[], TOKENS).unwrap();
        assert_eq!(r.positions[0][0], vec![0, 1, 2, 3, 3, 3, 3, 3, 3, 6, 7]);
        assert_eq!(r.positions[1][0], vec![0, 1, 2, 3, 3, 3, 4, 4, 4, 6, 7]);
        assert_eq!(r.positions[2][0], vec![0, 1, 2, 3, 4, 5, 3, 4, 5, 6, 7]);
        assert_eq!(r.deltas, vec![-3]);
    }

    #[test]
    fn video_frames_are_separate_grids_and_mismatches_are_errors() {
        // Two temporal patches of a 2 × 2 (merged 1 × 1) video, each its own run.
        let ids = vec![vec![1, 8, 2, 8, 3]];
        let r = rope_index(&ids, &[], &[[2, 2, 2]], TOKENS).unwrap();
        assert_eq!(r.positions[0][0], vec![0, 1, 2, 3, 4]);
        let err = rope_index(&[vec![1, 9, 9, 2]], &[[1, 4, 6]], &[], TOKENS).unwrap_err();
        assert!(err.message().contains("run of 2 image tokens"), "{err}");
        let err = rope_index(&[vec![1, 2]], &[[1, 2, 2]], &[], TOKENS).unwrap_err();
        assert!(err.message().contains("no tokens"), "{err}");
    }

    #[test]
    fn continuation_adds_the_delta() {
        assert_eq!(continuation(11, 2, &[-3])[1], vec![vec![8, 9]]);
    }
}
