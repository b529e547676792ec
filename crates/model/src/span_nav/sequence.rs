//! The token layout of a batch: which embedding fills each position, the multimodal positions and
//! the attention mask. Host-side only; `model` turns it into tensors.
//!
//! Rows are **left-padded** to the longest, so the tails (spatial query, spatial input and action
//! query tokens) sit at the same columns in every row and a continuation on the KV cache appends
//! to all rows at once. A pad position attends only to itself and no real token attends to a pad.
//! Every visual run is wrapped in the VLM's `<|vision_start|>` … `<|vision_end|>` tokens and gets
//! Qwen3-VL's 3D positions over its (merged, possibly pooled) grid; the learned tokens count as
//! text for the positions.

use crate::qwen3vl::InputError;
use crate::qwen3vl::position::{VisualTokens, rope_index};

/// A piece of one row, in order.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Segment {
    Text(Vec<u32>),
    /// The visual tokens of frame `frame` (an index into the batch's frames), in vision markers.
    Frame(usize),
    /// The `N` spatial query tokens (learned); their outputs are `h_out`.
    SpatialQuery,
    /// The `N` spatial input tokens `O2H(z_in)`.
    SpatialInput,
    /// The action query token (learned); its output is `E_act`.
    ActionQuery,
}

/// What fills one position.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Slot {
    Pad,
    Text(u32),
    /// Token `token` of frame `frame`.
    Visual {
        frame: usize,
        token: usize,
    },
    SpatialQuery(usize),
    /// Spatial input token `k` of the row.
    SpatialInput(usize),
    ActionQuery,
}

/// The left-padded slots of a batch, `[B][S]`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Layout {
    pub slots: Vec<Vec<Slot>>,
    /// `[h, w]` of each frame's token grid (LLM resolution).
    pub grids: Vec<[usize; 2]>,
}

/// The token ids that wrap visual runs and identify them for the positions.
#[derive(Debug, Clone, Copy)]
pub struct Markers {
    pub vision_start: u32,
    pub vision_end: u32,
    pub visual: VisualTokens,
}

/// The id a learned token stands in for when positions are computed: anything that is not a
/// visual token.
const LEARNED_TOKEN: u32 = u32::MAX;

impl Layout {
    /// Lays out `rows` (segments each) over frames with token grids `grids`; `spatial_tokens` is
    /// `N`.
    pub fn new(rows: &[Vec<Segment>], grids: &[[usize; 2]], spatial_tokens: usize, markers: Markers) -> Self {
        let mut slots: Vec<Vec<Slot>> = rows
            .iter()
            .map(|segments| {
                let mut row = Vec::new();
                for segment in segments {
                    match segment {
                        Segment::Text(ids) => row.extend(ids.iter().map(|&id| Slot::Text(id))),
                        &Segment::Frame(frame) => {
                            let [h, w] = grids[frame];
                            row.push(Slot::Text(markers.vision_start));
                            row.extend((0..h * w).map(|token| Slot::Visual { frame, token }));
                            row.push(Slot::Text(markers.vision_end));
                        }
                        Segment::SpatialQuery => row.extend((0..spatial_tokens).map(Slot::SpatialQuery)),
                        Segment::SpatialInput => row.extend((0..spatial_tokens).map(Slot::SpatialInput)),
                        Segment::ActionQuery => row.push(Slot::ActionQuery),
                    }
                }
                row
            })
            .collect();
        let len = slots.iter().map(Vec::len).max().unwrap_or(0);
        for row in &mut slots {
            let pad = len - row.len();
            row.splice(0..0, std::iter::repeat_n(Slot::Pad, pad));
        }
        Self { slots, grids: grids.to_vec() }
    }

    pub fn batch(&self) -> usize {
        self.slots.len()
    }

    pub fn len(&self) -> usize {
        self.slots.first().map_or(0, Vec::len)
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Columns holding `slot` kind in every row (the tails are aligned by the left padding).
    pub fn columns(&self, wanted: impl Fn(Slot) -> bool) -> Vec<usize> {
        self.slots.first().map_or(Vec::new(), |row| (0..row.len()).filter(|&c| wanted(row[c])).collect())
    }

    /// Multimodal positions `[3][B][S]` (0 at pads), from transformers' `get_rope_index` over the
    /// unpadded rows.
    pub fn positions(&self, markers: Markers) -> Result<[Vec<Vec<i64>>; 3], InputError> {
        let m = markers.visual.spatial_merge_size;
        let mut out: [Vec<Vec<i64>>; 3] = Default::default();
        for row in &self.slots {
            let real: Vec<Slot> = row.iter().copied().filter(|&s| s != Slot::Pad).collect();
            let ids: Vec<u32> = real
                .iter()
                .map(|s| match *s {
                    Slot::Text(id) => id,
                    Slot::Visual { .. } => markers.visual.image_token_id,
                    _ => LEARNED_TOKEN,
                })
                .collect();
            let mut frames: Vec<usize> = real
                .iter()
                .filter_map(|s| match *s {
                    Slot::Visual { frame, .. } => Some(frame),
                    _ => None,
                })
                .collect();
            frames.dedup();
            let grids: Vec<[usize; 3]> =
                frames.iter().map(|&f| [1, self.grids[f][0] * m, self.grids[f][1] * m]).collect();
            let rope = rope_index(&[ids], &grids, &[], markers.visual)?;
            let pad = row.len() - real.len();
            for (axis, all) in rope.positions.into_iter().zip(out.iter_mut()) {
                let mut padded = vec![0i64; pad];
                padded.extend(&axis[0]);
                all.push(padded);
            }
        }
        Ok(out)
    }

    /// Additive attention mask `[B, S, S]` (row-major; 0 = may attend, −∞ = may not): causal,
    /// no real query sees a pad, a pad sees itself; with `block_action_from_queries` the action
    /// query cannot see the spatial query tokens.
    pub fn mask(&self, block_action_from_queries: bool) -> Vec<f32> {
        let s = self.len();
        let mut mask = vec![f32::NEG_INFINITY; self.batch() * s * s];
        for (b, row) in self.slots.iter().enumerate() {
            for i in 0..s {
                let base = (b * s + i) * s;
                if row[i] == Slot::Pad {
                    mask[base + i] = 0.0;
                    continue;
                }
                for j in 0..=i {
                    let blocked = row[j] == Slot::Pad
                        || (block_action_from_queries
                            && row[i] == Slot::ActionQuery
                            && matches!(row[j], Slot::SpatialQuery(_)));
                    if !blocked {
                        mask[base + j] = 0.0;
                    }
                }
            }
        }
        mask
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MARKERS: Markers = Markers {
        vision_start: 90,
        vision_end: 91,
        visual: VisualTokens { image_token_id: 99, video_token_id: 98, spatial_merge_size: 2 },
    };

    fn layout() -> Layout {
        let rows = vec![
            vec![
                Segment::Text(vec![1, 2, 3]),
                Segment::Frame(0),
                Segment::SpatialQuery,
                Segment::ActionQuery,
            ],
            vec![Segment::Text(vec![4]), Segment::Frame(1), Segment::SpatialQuery, Segment::ActionQuery],
        ];
        Layout::new(&rows, &[[1, 2], [1, 2]], 1, MARKERS)
    }

    #[test]
    fn rows_are_left_padded_with_aligned_tails() {
        let l = layout();
        assert_eq!(l.len(), 9);
        assert_eq!(l.slots[1][..2], [Slot::Pad, Slot::Pad]);
        assert_eq!(l.columns(|s| s == Slot::ActionQuery), vec![8]);
        assert_eq!(l.columns(|s| matches!(s, Slot::SpatialQuery(_))), vec![7]);
        assert_eq!(l.slots[0][4], Slot::Visual { frame: 0, token: 0 });
    }

    #[test]
    fn positions_follow_get_rope_index_and_pads_get_zero() {
        let l = layout();
        let p = l.positions(MARKERS).unwrap();
        // Row 0: a b c <vs> [1×2 grid] <ve> Q A → t: 0 1 2 3 4 4 6 7 8; w: … 4 5 …
        assert_eq!(p[0][0], vec![0, 1, 2, 3, 4, 4, 6, 7, 8]);
        assert_eq!(p[2][0], vec![0, 1, 2, 3, 4, 5, 6, 7, 8]);
        assert_eq!(p[0][1], vec![0, 0, 0, 1, 2, 2, 4, 5, 6]);
    }

    #[test]
    fn the_mask_is_causal_hides_pads_and_can_hide_the_queries_from_the_action() {
        let l = layout();
        let s = l.len();
        let m = l.mask(false);
        let at = |m: &[f32], b: usize, i: usize, j: usize| m[(b * s + i) * s + j];
        assert_eq!(at(&m, 0, 8, 7), 0.0, "the action query sees the spatial query");
        assert_eq!(at(&m, 0, 7, 8), f32::NEG_INFINITY, "causal");
        assert_eq!(at(&m, 1, 5, 0), f32::NEG_INFINITY, "no real token sees a pad");
        assert_eq!(at(&m, 1, 0, 0), 0.0, "a pad sees itself");
        let blocked = l.mask(true);
        assert_eq!(at(&blocked, 0, 8, 7), f32::NEG_INFINITY);
        assert_eq!(at(&blocked, 0, 8, 6), 0.0);
    }
}
