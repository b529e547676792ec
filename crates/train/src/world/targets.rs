//! World pretraining's dense targets, computed on the host from what the dataset stores: each
//! vision patch's log-depth from the rendered depth map, the bird's-eye occupancy of the
//! step's occupancy crop, and the goal its prompt restates.

/// Depths are clamped to `[MIN_DEPTH, MAX_DEPTH]` metres before the logarithm; a pixel with no
/// surface within range counts as `MAX_DEPTH` (the renderer's range).
pub const MIN_DEPTH: f32 = 0.05;
pub const MAX_DEPTH: f32 = 40.0;

/// `ln(clamp(d, MIN_DEPTH, MAX_DEPTH))`, with `+∞` (no surface) as `MAX_DEPTH`.
pub fn log_depth(d: f32) -> f32 {
    if d.is_finite() { d.clamp(MIN_DEPTH, MAX_DEPTH).ln() } else { MAX_DEPTH.ln() }
}

/// The mean log-depth ([`log_depth`]) of each vision patch of a `width × height` depth map
/// (metres along the optical axis, row-major) that the vision tower sees as a `[gh, gw]` patch
/// grid, merged `merge × merge` into tokens: `[(gh / merge) · (gw / merge) · merge²]`, token by
/// token row-major over the merged grid, each token's patches row-major — the order of
/// `FrameTokens::embeds` and of the merger's inputs. A patch averages the source pixels whose
/// centres fall in it, so a resized image's patches cover the same part of the view; a patch no
/// pixel centre falls in (an upscaled image) takes the pixel under its centre.
pub fn patch_log_depth(
    depth: &[f32],
    width: usize,
    height: usize,
    grid: [usize; 2],
    merge: usize,
) -> Vec<f32> {
    assert_eq!(depth.len(), width * height, "a depth map of {width} × {height} pixels");
    let [gh, gw] = grid;
    assert!(gh % merge == 0 && gw % merge == 0, "a patch grid {grid:?} divisible by the merge {merge}");
    let (mut sums, mut counts) = (vec![0.0f64; gh * gw], vec![0u32; gh * gw]);
    for row in 0..height {
        let pr = ((row as f64 + 0.5) * gh as f64 / height as f64) as usize;
        for col in 0..width {
            let pc = ((col as f64 + 0.5) * gw as f64 / width as f64) as usize;
            sums[pr * gw + pc] += f64::from(log_depth(depth[row * width + col]));
            counts[pr * gw + pc] += 1;
        }
    }
    let patch = |pr: usize, pc: usize| -> f32 {
        let i = pr * gw + pc;
        if counts[i] > 0 {
            (sums[i] / f64::from(counts[i])) as f32
        } else {
            let row = ((pr as f64 + 0.5) * height as f64 / gh as f64) as usize;
            let col = ((pc as f64 + 0.5) * width as f64 / gw as f64) as usize;
            log_depth(depth[row.min(height - 1) * width + col.min(width - 1)])
        }
    };
    let mut out = Vec::with_capacity(gh * gw);
    for tr in 0..gh / merge {
        for tc in 0..gw / merge {
            for a in 0..merge {
                for b in 0..merge {
                    out.push(patch(tr * merge + a, tc * merge + b));
                }
            }
        }
    }
    out
}

/// The bird's-eye occupancy of a dense `[Z, X, Y]` grid (0/1, row-major) pooled `pool × pool`
/// in x and y: a cell is 1 when any voxel of its columns is occupied. `[⌈X/pool⌉ · ⌈Y/pool⌉]`,
/// row-major (x, then y); the last row or column of cells may cover fewer voxels.
pub fn bev_cells(dense: &[f32], [z, x, y]: [usize; 3], pool: usize) -> Vec<f32> {
    assert_eq!(dense.len(), z * x * y, "a dense grid of {z} × {x} × {y}");
    assert!(pool > 0, "a pool of at least one voxel");
    let (cx, cy) = (x.div_ceil(pool), y.div_ceil(pool));
    let mut cells = vec![0.0f32; cx * cy];
    for k in 0..z {
        for i in 0..x {
            for j in 0..y {
                if dense[(k * x + i) * y + j] > 0.5 {
                    cells[(i / pool) * cy + j / pool] = 1.0;
                }
            }
        }
    }
    cells
}

/// The number of bird's-eye cells of a `[Z, X, Y]` grid pooled `pool × pool`.
pub fn bev_len([_, x, y]: [usize; 3], pool: usize) -> usize {
    x.div_ceil(pool) * y.div_ceil(pool)
}

/// What the goal term regresses of a goal restated in the robot frame (`g = (x, y)` metres, x
/// forward, y left; `model::span_nav::step_goal`): `[cos θ, sin θ, ln(1 + d)]`, its bearing
/// `θ = atan2(y, x)` on the unit circle (no jump at ±180°) and its distance `d = |g|` on a log
/// scale, the two numbers the prompt's `Goal:` line states.
pub fn goal_features([x, y]: [f64; 2]) -> [f32; 3] {
    let d = x.hypot(y);
    let (sin, cos) = if d > 0.0 { (y / d, x / d) } else { (0.0, 1.0) };
    [cos as f32, sin as f32, d.ln_1p() as f32]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn goal_features_are_the_bearing_on_the_circle_and_the_log_distance() {
        let close = |a: [f32; 3], b: [f64; 3]| a.iter().zip(b).all(|(a, b)| (f64::from(*a) - b).abs() < 1e-6);
        // 2 m straight ahead; 3 m to the left; (-1, -1): 135° to the right, √2 m away.
        assert!(close(goal_features([2.0, 0.0]), [1.0, 0.0, 3.0f64.ln()]));
        assert!(close(goal_features([0.0, 3.0]), [0.0, 1.0, 4.0f64.ln()]));
        let h = std::f64::consts::FRAC_1_SQRT_2;
        assert!(close(goal_features([-1.0, -1.0]), [-h, -h, (1.0 + 2.0f64.sqrt()).ln()]));
        // At the goal the bearing is taken as straight ahead.
        assert_eq!(goal_features([0.0, 0.0]), [1.0, 0.0, 0.0]);
    }

    #[test]
    fn log_depth_clamps_and_counts_no_surface_as_the_range() {
        assert_eq!(log_depth(f32::INFINITY), MAX_DEPTH.ln());
        assert_eq!(log_depth(1e6), MAX_DEPTH.ln());
        assert_eq!(log_depth(0.0), MIN_DEPTH.ln());
        assert!((log_depth(2.0) - 2.0f32.ln()).abs() < 1e-7);
    }

    #[test]
    fn patches_average_their_pixels_in_the_merger_order() {
        // 4 × 4 pixels, a 2 × 2 patch grid, merge 2: one token of four patches of 2 × 2 pixels.
        let depth: Vec<f32> = (0..16).map(|i| 1.0 + i as f32).collect();
        let got = patch_log_depth(&depth, 4, 4, [2, 2], 2);
        let mean = |idx: [usize; 4]| idx.iter().map(|&i| log_depth(depth[i])).sum::<f32>() / 4.0;
        let want = [mean([0, 1, 4, 5]), mean([2, 3, 6, 7]), mean([8, 9, 12, 13]), mean([10, 11, 14, 15])];
        for (g, w) in got.iter().zip(want) {
            assert!((g - w).abs() < 1e-6, "{got:?} vs {want:?}");
        }
        assert_eq!(got.len(), 4);
    }

    #[test]
    fn tokens_run_row_major_over_the_merged_grid() {
        // 8 × 4 pixels (width 8), patches of 1 pixel (grid [4, 8]), merge 2: tokens of 2 × 2
        // pixels, 2 rows of 4 tokens; token (r, c)'s first patch is pixel (2r, 2c).
        let depth: Vec<f32> = (0..32).map(|i| 1.0 + i as f32).collect();
        let got = patch_log_depth(&depth, 8, 4, [4, 8], 2);
        assert_eq!(got.len(), 32);
        for t in 0..8 {
            let (r, c) = (t / 4, t % 4);
            let want = [
                (2 * r) * 8 + 2 * c,
                (2 * r) * 8 + 2 * c + 1,
                (2 * r + 1) * 8 + 2 * c,
                (2 * r + 1) * 8 + 2 * c + 1,
            ];
            for (k, &pixel) in want.iter().enumerate() {
                assert_eq!(got[t * 4 + k], log_depth(depth[pixel]), "token {t}, patch {k}");
            }
        }
    }

    #[test]
    fn an_upscaled_map_gives_each_patch_the_pixel_under_its_centre() {
        // 2 × 2 pixels seen as a 4 × 4 patch grid: every patch lies inside one pixel.
        let depth = [1.0, 2.0, f32::INFINITY, 4.0];
        let got = patch_log_depth(&depth, 2, 2, [4, 4], 2);
        // Token 0 covers patches (0..2, 0..2): all inside pixel 0.
        assert!(got[..4].iter().all(|&v| v == log_depth(1.0)), "{got:?}");
        // Token 2 (second token row, first column) lies in pixel 2, no surface.
        assert!(got[8..12].iter().all(|&v| v == MAX_DEPTH.ln()), "{got:?}");
    }

    #[test]
    fn a_bev_cell_is_occupied_when_any_voxel_of_its_columns_is() {
        // [Z, X, Y] = [2, 3, 4], pooled 2: cells ⌈3/2⌉ × ⌈4/2⌉ = 2 × 2.
        let shape = [2, 3, 4];
        let at = |z: usize, x: usize, y: usize| (z * 3 + x) * 4 + y;
        let mut dense = vec![0.0f32; 24];
        dense[at(1, 2, 1)] = 1.0; // → cell (1, 0)
        dense[at(0, 0, 3)] = 1.0; // → cell (0, 1)
        assert_eq!(bev_cells(&dense, shape, 2), vec![0.0, 1.0, 1.0, 0.0]);
        assert_eq!(bev_len(shape, 2), 4);
        // Brute force over every cell for a random grid.
        let mut rng = data::rng::Rng::new(3);
        let dense: Vec<f32> = (0..24).map(|_| if rng.chance(0.1) { 1.0 } else { 0.0 }).collect();
        let cells = bev_cells(&dense, shape, 2);
        for (ci, cj) in (0..2).flat_map(|i| (0..2).map(move |j| (i, j))) {
            let any = (0..2).any(|k| {
                (ci * 2..(ci * 2 + 2).min(3))
                    .any(|i| (cj * 2..cj * 2 + 2).any(|j| dense[(k * 3 + i) * 4 + j] > 0.5))
            });
            assert_eq!(cells[ci * 2 + cj], if any { 1.0 } else { 0.0 });
        }
    }
}
