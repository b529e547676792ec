//! Outdoor urban scenes: a street crossing with sidewalks and zebra crossings, kerbs, building
//! fronts, trees, poles, benches, bins and parked cars.

use serde::{Deserialize, Serialize};

use super::material::material;
use super::voxels::{ObjectInfo, VoxelWorld};
use crate::config::{Invalid, Validate, require_positive_all};
use crate::grid::AxisSpec;
use crate::rng::Rng;

/// Size and contents of an urban scene.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct UrbanConfig {
    /// Scene extent, metres (x, y).
    pub width: f64,
    pub depth: f64,
    pub road_width: f64,
    pub sidewalk_width: f64,
    /// Building heights range, metres (the world is 6 m tall).
    pub building_height: [f64; 2],
    /// Street furniture (trees, poles, benches, bins) per sidewalk side.
    pub furniture_per_side: usize,
    /// Parked cars per road.
    pub cars_per_road: usize,
}

impl Default for UrbanConfig {
    fn default() -> Self {
        Self {
            width: 28.0,
            depth: 24.0,
            road_width: 7.0,
            sidewalk_width: 3.5,
            building_height: [3.5, 5.8],
            furniture_per_side: 3,
            cars_per_road: 2,
        }
    }
}

impl Validate for UrbanConfig {
    fn validate(&self) -> Result<(), Invalid> {
        require_positive_all(&[
            ("width", self.width),
            ("depth", self.depth),
            ("road_width", self.road_width),
            ("sidewalk_width", self.sidewalk_width),
        ])?;
        let street = self.road_width + 2.0 * self.sidewalk_width;
        if street + 4.0 > self.width.min(self.depth) {
            return Err(Invalid::new("width", "the scene must be at least the street plus 4 m each way"));
        }
        let [lo, hi] = self.building_height;
        if !(lo > 0.0 && hi >= lo && hi <= 5.9) {
            return Err(Invalid::new("building_height", "expected 0 < min <= max <= 5.9 m"));
        }
        Ok(())
    }
}

/// Generates an urban scene: two streets crossing at the centre. The same `seed` gives the same
/// world, voxel for voxel.
pub fn generate_urban(config: &UrbanConfig, seed: u64) -> VoxelWorld {
    let c = config;
    let mut rng = Rng::new(seed);
    let mut world = VoxelWorld::new(
        AxisSpec::new(0.0, c.width, 0.05),
        AxisSpec::new(0.0, c.depth, 0.05),
        AxisSpec::new(0.0, 6.0, 0.1),
        material("sidewalk"),
    );
    let (cx, cy) = (rng.range(c.width * 0.4, c.width * 0.6), rng.range(c.depth * 0.4, c.depth * 0.6));
    let (hr, sw) = (c.road_width / 2.0, c.sidewalk_width);
    let asphalt = material("asphalt");
    // Roads along x (at y = cy) and along y (at x = cx).
    world.paint_ground([0.0, cy - hr, c.width, cy + hr], asphalt);
    world.paint_ground([cx - hr, 0.0, cx + hr, c.depth], asphalt);
    // Zebra crossings on each arm, just outside the junction.
    let stripes = |world: &mut VoxelWorld, b: [f64; 4], along_x: bool| {
        world.paint_ground(b, material("crossing asphalt"));
        let (lo, hi) = if along_x { (b[0], b[2]) } else { (b[1], b[3]) };
        let mut s = lo;
        while s + 0.5 <= hi {
            let stripe = if along_x { [s, b[1], s + 0.5, b[3]] } else { [b[0], s, b[2], s + 0.5] };
            world.paint_ground(stripe, material("crossing paint"));
            s += 1.0;
        }
    };
    let w = 3.0; // crossing width
    let crossings = [
        ([cx - hr - sw - w, cy - hr, cx - hr - sw, cy + hr], true),
        ([cx + hr + sw, cy - hr, cx + hr + sw + w, cy + hr], true),
        ([cx - hr, cy - hr - sw - w, cx + hr, cy - hr - sw], false),
        ([cx - hr, cy + hr + sw, cx + hr, cy + hr + sw + w], false),
    ];
    for (b, along_x) in crossings {
        // The stripes run across the road: they alternate along the road's direction.
        stripes(&mut world, b, !along_x);
    }
    // Kerbs (0.1 m high, 0.1 m wide) along both road edges, open at the crossings.
    let kerb = material("grey stone");
    let x_gaps: Vec<[f64; 2]> = crossings.iter().filter(|(_, a)| *a).map(|(b, _)| [b[0], b[2]]).collect();
    let y_gaps: Vec<[f64; 2]> = crossings.iter().filter(|(_, a)| !*a).map(|(b, _)| [b[1], b[3]]).collect();
    for y in [cy - hr - 0.1, cy + hr] {
        for [a, b] in open_segments([0.0, c.width], &[[cx - hr - 0.1, cx + hr + 0.1]], &x_gaps) {
            world.fill_box([a, y, 0.0, b, y + 0.1, 0.1], kerb, 0);
        }
    }
    for x in [cx - hr - 0.1, cx + hr] {
        for [a, b] in open_segments([0.0, c.depth], &[[cy - hr - 0.1, cy + hr + 0.1]], &y_gaps) {
            world.fill_box([x, a, 0.0, x + 0.1, b, 0.1], kerb, 0);
        }
    }
    // Building fronts behind the sidewalks, in each of the four blocks.
    let blocks = [
        [0.0, 0.0, cx - hr - sw, cy - hr - sw],
        [cx + hr + sw, 0.0, c.width, cy - hr - sw],
        [0.0, cy + hr + sw, cx - hr - sw, c.depth],
        [cx + hr + sw, cy + hr + sw, c.width, c.depth],
    ];
    for block in blocks {
        buildings(&mut world, &mut rng, c, block, [cx, cy]);
    }
    // Street furniture on the sidewalks, and parked cars along the kerbs.
    let sidewalks = [
        ([0.0, cy - hr - sw, c.width, cy - hr - 0.1], true),
        ([0.0, cy + hr + 0.1, c.width, cy + hr + sw], true),
        ([cx - hr - sw, 0.0, cx - hr - 0.1, c.depth], false),
        ([cx + hr + 0.1, 0.0, cx + hr + sw, c.depth], false),
    ];
    let mut taken: Vec<[f64; 4]> = crossings.iter().map(|(b, _)| grow(*b, 1.5)).collect();
    taken.push([cx - hr - sw - 0.5, cy - hr - sw - 0.5, cx + hr + sw + 0.5, cy + hr + sw + 0.5]);
    for (side, along_x) in sidewalks {
        for _ in 0..c.furniture_per_side {
            furniture(&mut world, &mut rng, side, along_x, &mut taken);
        }
    }
    for (road, along_x) in
        [([0.0, cy - hr, c.width, cy + hr], true), ([cx - hr, 0.0, cx + hr, c.depth], false)]
    {
        for _ in 0..c.cars_per_road {
            car(&mut world, &mut rng, road, along_x, &mut taken);
        }
    }
    world
}

/// `[lo, hi]` minus the `holes` and the `gaps`, as segments.
fn open_segments(span: [f64; 2], holes: &[[f64; 2]], gaps: &[[f64; 2]]) -> Vec<[f64; 2]> {
    let mut cuts: Vec<[f64; 2]> = holes.iter().chain(gaps).copied().collect();
    cuts.sort_by(|a, b| a[0].total_cmp(&b[0]));
    let mut out = Vec::new();
    let mut at = span[0];
    for [a, b] in cuts {
        if a > at {
            out.push([at, a.min(span[1])]);
        }
        at = at.max(b);
    }
    if at < span[1] {
        out.push([at, span[1]]);
    }
    out
}

fn grow(b: [f64; 4], by: f64) -> [f64; 4] {
    [b[0] - by, b[1] - by, b[2] + by, b[3] + by]
}

fn overlaps(a: [f64; 4], b: [f64; 4]) -> bool {
    a[0] < b[2] && b[0] < a[2] && a[1] < b[3] && b[1] < a[3]
}

/// Buildings along the block's edges that face the streets, leaving the block's inside open.
fn buildings(world: &mut VoxelWorld, rng: &mut Rng, c: &UrbanConfig, block: [f64; 4], centre: [f64; 2]) {
    let [x0, y0, x1, y1] = block;
    if x1 - x0 < 2.0 || y1 - y0 < 2.0 {
        return;
    }
    let depth = rng.range(1.5, 2.5).min((x1 - x0).min(y1 - y0) - 0.5);
    // The block edges nearest the streets.
    let front_x = if centre[0] > x1 { x1 - depth } else { x0 };
    let front_y = if centre[1] > y1 { y1 - depth } else { y0 };
    let row = |world: &mut VoxelWorld, rng: &mut Rng, along_x: bool| {
        let (lo, hi) = if along_x { (x0, x1) } else { (y0, y1) };
        let mut at = lo;
        while at < hi - 1.0 {
            let len = rng.range(4.0, 9.0).min(hi - at);
            let height = rng.range(c.building_height[0], c.building_height[1]);
            let name = ["brick", "grey stone", "glass", "beige wall"][rng.below(4) as usize];
            let b = if along_x {
                [at, front_y, 0.0, at + len, front_y + depth, height]
            } else {
                [front_x, at, 0.0, front_x + depth, at + len, height]
            };
            let label = world.add_object(ObjectInfo {
                name: "building".into(),
                colour: name.split(' ').next().unwrap_or(name).to_owned(),
                room: None,
                bounds: b,
            });
            world.fill_box(b, material(name), label);
            at += len + rng.range(0.0, 0.6);
        }
    };
    row(world, rng, true);
    row(world, rng, false);
}

fn furniture(
    world: &mut VoxelWorld,
    rng: &mut Rng,
    side: [f64; 4],
    along_x: bool,
    taken: &mut Vec<[f64; 4]>,
) {
    let kind = rng.below(4);
    let size = match kind {
        0 => [0.3, 0.3],   // tree trunk
        1 => [0.12, 0.12], // pole
        2 => [1.4, 0.5],   // bench
        _ => [0.5, 0.5],   // bin
    };
    let [w, d] = if along_x { size } else { [size[1], size[0]] };
    // Near the kerb side of the sidewalk, leaving most of it to walk on.
    for _ in 0..20 {
        let x = rng.range(side[0] + 0.3, side[2] - w - 0.3);
        let y = rng.range(side[1] + 0.3, side[3] - d - 0.3);
        let foot = [x, y, x + w, y + d];
        let keep = grow(foot, if kind == 0 { 1.0 } else { 0.6 });
        if taken.iter().any(|&t| overlaps(keep, t))
            || side[2] - side[0] < w + 0.6
            || side[3] - side[1] < d + 0.6
        {
            continue;
        }
        taken.push(keep);
        let (name, colour) = match kind {
            0 => ("tree", "green"),
            1 => ("pole", "black"),
            2 => ("bench", "brown"),
            _ => ("bin", "green"),
        };
        let top = match kind {
            0 => 3.6,
            1 => 3.2,
            2 => 0.9,
            _ => 0.9,
        };
        let label = world.add_object(ObjectInfo {
            name: name.into(),
            colour: colour.into(),
            room: None,
            bounds: [x, y, 0.0, x + w, y + d, top],
        });
        match kind {
            0 => {
                world.fill_box([x, y, 0.0, x + w, y + d, 2.2], material("tree bark"), label);
                let (mx, my) = (x + w / 2.0, y + d / 2.0);
                world.fill_box([mx - 0.9, my - 0.9, 2.2, mx + 0.9, my + 0.9, 3.6], material("leaves"), label);
            }
            1 => {
                world.fill_box([x, y, 0.0, x + w, y + d, 3.2], material("black metal"), label);
            }
            2 => {
                world.fill_box([x, y, 0.4, x + w, y + d, 0.5], material("brown wood"), label);
                let back = if along_x {
                    [x, y + d - 0.08, 0.5, x + w, y + d, 0.9]
                } else {
                    [x + w - 0.08, y, 0.5, x + w, y + d, 0.9]
                };
                world.fill_box(back, material("brown wood"), label);
                for (lx, ly) in [(x, y), (x + w - 0.1, y), (x, y + d - 0.1), (x + w - 0.1, y + d - 0.1)] {
                    world.fill_box([lx, ly, 0.0, lx + 0.1, ly + 0.1, 0.4], material("black metal"), label);
                }
            }
            _ => world.fill_box([x, y, 0.0, x + w, y + d, 0.9], material("green fabric"), label),
        }
        return;
    }
}

fn car(world: &mut VoxelWorld, rng: &mut Rng, road: [f64; 4], along_x: bool, taken: &mut Vec<[f64; 4]>) {
    let (length, width) = (4.2, 1.8);
    for _ in 0..20 {
        // Parked against one of the two kerbs.
        let near_low = rng.chance(0.5);
        let (x, y, w, d) = if along_x {
            let x = rng.range(road[0] + 0.5, road[2] - length - 0.5);
            let y = if near_low { road[1] + 0.2 } else { road[3] - width - 0.2 };
            (x, y, length, width)
        } else {
            let y = rng.range(road[1] + 0.5, road[3] - length - 0.5);
            let x = if near_low { road[0] + 0.2 } else { road[2] - width - 0.2 };
            (x, y, width, length)
        };
        let foot = [x, y, x + w, y + d];
        if taken.iter().any(|&t| overlaps(grow(foot, 0.5), t)) {
            continue;
        }
        taken.push(grow(foot, 0.5));
        let paint = ["car paint", "blue fabric", "white wood", "black metal"][rng.below(4) as usize];
        let colour =
            ["red", "blue", "white", "black"][["car paint", "blue fabric", "white wood", "black metal"]
                .iter()
                .position(|p| *p == paint)
                .unwrap_or(0)];
        let label = world.add_object(ObjectInfo {
            name: "car".into(),
            colour: colour.into(),
            room: None,
            bounds: [x, y, 0.0, x + w, y + d, 1.5],
        });
        world.fill_box([x, y, 0.1, x + w, y + d, 1.0], material(paint), label);
        let inset = 0.8;
        let cabin = if along_x {
            [x + inset, y + 0.1, 1.0, x + w - inset, y + d - 0.1, 1.5]
        } else {
            [x + 0.1, y + inset, 1.0, x + w - 0.1, y + d - inset, 1.5]
        };
        world.fill_box(cabin, material("glass"), label);
        for (wx, wy) in [(0.3, 0.0), (w - 0.9, 0.0), (0.3, d - 0.2), (w - 0.9, d - 0.2)] {
            let (ww, wd) = if along_x { (0.6, 0.2) } else { (0.2, 0.6) };
            let (ox, oy) = if along_x { (wx, wy) } else { (wy.min(w - 0.2), wx.min(d - 0.6)) };
            world.fill_box(
                [x + ox, y + oy, 0.0, x + ox + ww, y + oy + wd, 0.1],
                material("black metal"),
                label,
            );
        }
        return;
    }
}
