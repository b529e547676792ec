//! Indoor scenes: rooms of varied size split from a floor plan, joined by doors, each with a
//! type and furniture that has real 3D structure (tables and desks with free space under the
//! top, chairs with backs, sofas, beds, shelves, pillars, low clutter).

use serde::{Deserialize, Serialize};

use super::material::material;
use super::voxels::{ObjectInfo, Room, VoxelWorld};
use crate::config::{Invalid, Validate, require_positive_all};
use crate::grid::AxisSpec;
use crate::rng::Rng;

/// Room types, with the furniture each gets.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RoomKind {
    Kitchen,
    Bedroom,
    Office,
    LivingRoom,
    Bathroom,
    Hallway,
}

impl RoomKind {
    const ALL: [RoomKind; 6] = [
        RoomKind::Kitchen,
        RoomKind::Bedroom,
        RoomKind::Office,
        RoomKind::LivingRoom,
        RoomKind::Bathroom,
        RoomKind::Hallway,
    ];

    /// The room's name in instructions.
    pub fn name(self) -> &'static str {
        match self {
            RoomKind::Kitchen => "kitchen",
            RoomKind::Bedroom => "bedroom",
            RoomKind::Office => "office",
            RoomKind::LivingRoom => "living room",
            RoomKind::Bathroom => "bathroom",
            RoomKind::Hallway => "hallway",
        }
    }

    fn floor(self) -> &'static str {
        match self {
            RoomKind::Kitchen | RoomKind::Bathroom => "tile floor",
            RoomKind::Bedroom | RoomKind::Office => "carpet",
            RoomKind::LivingRoom | RoomKind::Hallway => "wood floor",
        }
    }
}

/// Size and contents of an indoor scene.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct IndoorConfig {
    /// Floor plan extent, metres (x, y).
    pub width: f64,
    pub depth: f64,
    /// Rooms are not split below this side length, metres.
    pub min_room: f64,
    pub wall_height: f64,
    pub wall_thickness: f64,
    pub door_width: f64,
    /// Furniture pieces per room (at most; fewer when they do not fit).
    pub furniture_per_room: usize,
    /// Chance that a room gets a pillar.
    pub pillar_chance: f64,
    /// Low clutter boxes per room.
    pub clutter_per_room: usize,
    /// Free space kept between furniture pieces and in front of doors, metres.
    pub passage: f64,
}

impl Default for IndoorConfig {
    fn default() -> Self {
        Self {
            width: 10.0,
            depth: 8.0,
            min_room: 2.8,
            wall_height: 2.4,
            wall_thickness: 0.1,
            door_width: 1.0,
            furniture_per_room: 4,
            pillar_chance: 0.3,
            clutter_per_room: 2,
            passage: 0.7,
        }
    }
}

impl Validate for IndoorConfig {
    fn validate(&self) -> Result<(), Invalid> {
        require_positive_all(&[
            ("width", self.width),
            ("depth", self.depth),
            ("min_room", self.min_room),
            ("wall_height", self.wall_height),
            ("wall_thickness", self.wall_thickness),
            ("door_width", self.door_width),
            ("passage", self.passage),
        ])?;
        if self.door_width + 2.0 * self.wall_thickness >= self.min_room {
            return Err(Invalid::new("door_width", "doors must be narrower than the smallest room"));
        }
        if !(0.0..=1.0).contains(&self.pillar_chance) {
            return Err(Invalid::new("pillar_chance", "expected a probability in 0..=1"));
        }
        Ok(())
    }
}

/// A wall segment with its door gap, before voxelisation.
struct Wall {
    /// `[x0, y0, x1, y1]`, an axis-aligned strip.
    strip: [f64; 4],
    /// Door gap along the wall, `[start, end]` on the wall's long axis.
    door: Option<[f64; 2]>,
}

/// Generates an indoor scene. The same `seed` gives the same world, voxel for voxel.
pub fn generate_indoor(config: &IndoorConfig, seed: u64) -> VoxelWorld {
    let mut rng = Rng::new(seed);
    let c = config;
    let mut world = VoxelWorld::new(
        AxisSpec::new(0.0, c.width, 0.05),
        AxisSpec::new(0.0, c.depth, 0.05),
        AxisSpec::new(0.0, (c.wall_height / 0.1).ceil() * 0.1 + 0.1, 0.1),
        material("wood floor"),
    );
    world.ceiling = Some(c.wall_height);
    let wall_material = material(["white wall", "beige wall", "grey wall"][rng.below(3) as usize]);
    // Floor plan: split rectangles until they are small, a door in every split wall.
    let mut rooms = vec![[0.0, 0.0, c.width, c.depth]];
    let mut walls = Vec::new();
    let mut i = 0;
    while i < rooms.len() {
        let [x0, y0, x1, y1] = rooms[i];
        let (w, d) = (x1 - x0, y1 - y0);
        let split_x = w >= d;
        let long = if split_x { w } else { d };
        if long < 2.0 * c.min_room || rooms.len() >= 8 {
            i += 1;
            continue;
        }
        let at = rng.range(c.min_room, long - c.min_room);
        let (a, b, wall) = if split_x {
            let x = x0 + at;
            (
                [x0, y0, x, y1],
                [x, y0, x1, y1],
                [x - c.wall_thickness / 2.0, y0, x + c.wall_thickness / 2.0, y1],
            )
        } else {
            let y = y0 + at;
            (
                [x0, y0, x1, y],
                [x0, y, x1, y1],
                [x0, y - c.wall_thickness / 2.0, x1, y + c.wall_thickness / 2.0],
            )
        };
        let (lo, hi) = if split_x { (y0, y1) } else { (x0, x1) };
        let start = rng.range(lo + 0.3, hi - 0.3 - c.door_width);
        walls.push(Wall { strip: wall, door: Some([start, start + c.door_width]) });
        rooms[i] = a;
        rooms.push(b);
    }
    let t = c.wall_thickness;
    for strip in [
        [0.0, 0.0, c.width, t],
        [0.0, c.depth - t, c.width, c.depth],
        [0.0, 0.0, t, c.depth],
        [c.width - t, 0.0, c.width, c.depth],
    ] {
        walls.push(Wall { strip, door: None });
    }
    for wall in &walls {
        voxelise_wall(&mut world, wall, c.wall_height, wall_material);
    }
    // Door openings stay clear of furniture: a square of `passage` on each side.
    let keep_clear: Vec<[f64; 4]> = walls
        .iter()
        .filter_map(|w| {
            let [sx0, sy0, sx1, sy1] = w.strip;
            let [a, b] = w.door?;
            let p = c.passage + 0.2;
            Some(if sx1 - sx0 < sy1 - sy0 { [sx0 - p, a, sx1 + p, b] } else { [a, sy0 - p, b, sy1 + p] })
        })
        .collect();
    for (r, &bounds) in rooms.iter().enumerate() {
        let kind = RoomKind::ALL[rng.below(RoomKind::ALL.len() as u64) as usize];
        world.paint_ground(bounds, material(kind.floor()));
        world.rooms.push(Room { kind: kind.name().to_owned(), bounds });
        furnish(&mut world, &mut rng, c, r, kind, bounds, &keep_clear);
    }
    world
}

fn voxelise_wall(world: &mut VoxelWorld, wall: &Wall, height: f64, m: u8) {
    let [x0, y0, x1, y1] = wall.strip;
    let Some([a, b]) = wall.door else {
        world.fill_box([x0, y0, 0.0, x1, y1, height], m, 0);
        return;
    };
    if x1 - x0 < y1 - y0 {
        world.fill_box([x0, y0, 0.0, x1, a, height], m, 0);
        world.fill_box([x0, b, 0.0, x1, y1, height], m, 0);
        world.fill_box([x0, a, 2.0, x1, b, height], m, 0); // lintel
    } else {
        world.fill_box([x0, y0, 0.0, a, y1, height], m, 0);
        world.fill_box([b, y0, 0.0, x1, y1, height], m, 0);
        world.fill_box([a, y0, 2.0, b, y1, height], m, 0);
    }
}

/// One piece of furniture: a name, its footprint size and how to build it in its box.
struct Piece {
    name: &'static str,
    size: [f64; 2],
    build: fn(&mut VoxelWorld, [f64; 4], u8, u8, u16),
    /// Main and secondary material names to choose from.
    main: &'static [&'static str],
    second: &'static str,
}

fn table(world: &mut VoxelWorld, [x0, y0, x1, y1]: [f64; 4], top: u8, legs: u8, label: u16) {
    world.fill_box([x0, y0, 0.7, x1, y1, 0.8], top, label);
    for (x, y) in [(x0, y0), (x1 - 0.05, y0), (x0, y1 - 0.05), (x1 - 0.05, y1 - 0.05)] {
        world.fill_box([x, y, 0.0, x + 0.05, y + 0.05, 0.7], legs, label);
    }
}

fn low_table(world: &mut VoxelWorld, [x0, y0, x1, y1]: [f64; 4], top: u8, legs: u8, label: u16) {
    world.fill_box([x0, y0, 0.4, x1, y1, 0.5], top, label);
    for (x, y) in [(x0, y0), (x1 - 0.05, y0), (x0, y1 - 0.05), (x1 - 0.05, y1 - 0.05)] {
        world.fill_box([x, y, 0.0, x + 0.05, y + 0.05, 0.4], legs, label);
    }
}

fn chair(world: &mut VoxelWorld, [x0, y0, x1, y1]: [f64; 4], seat: u8, legs: u8, label: u16) {
    world.fill_box([x0, y0, 0.4, x1, y1, 0.5], seat, label);
    world.fill_box([x0, y1 - 0.05, 0.5, x1, y1, 0.9], seat, label);
    for (x, y) in [(x0, y0), (x1 - 0.05, y0), (x0, y1 - 0.05), (x1 - 0.05, y1 - 0.05)] {
        world.fill_box([x, y, 0.0, x + 0.05, y + 0.05, 0.4], legs, label);
    }
}

fn sofa(world: &mut VoxelWorld, [x0, y0, x1, y1]: [f64; 4], fabric: u8, _: u8, label: u16) {
    world.fill_box([x0, y0, 0.0, x1, y1, 0.45], fabric, label);
    world.fill_box([x0, y1 - 0.2, 0.45, x1, y1, 0.85], fabric, label);
    world.fill_box([x0, y0, 0.45, x0 + 0.15, y1, 0.65], fabric, label);
    world.fill_box([x1 - 0.15, y0, 0.45, x1, y1, 0.65], fabric, label);
}

fn bed(world: &mut VoxelWorld, [x0, y0, x1, y1]: [f64; 4], cover: u8, frame: u8, label: u16) {
    world.fill_box([x0, y0, 0.0, x1, y1, 0.3], frame, label);
    world.fill_box([x0, y0, 0.3, x1, y1, 0.5], cover, label);
    world.fill_box([x0, y1 - 0.1, 0.5, x1, y1, 1.0], frame, label);
}

fn shelf(world: &mut VoxelWorld, [x0, y0, x1, y1]: [f64; 4], wood: u8, _: u8, label: u16) {
    world.fill_box([x0, y0, 0.0, x0 + 0.05, y1, 1.8], wood, label);
    world.fill_box([x1 - 0.05, y0, 0.0, x1, y1, 1.8], wood, label);
    for z in [0.0, 0.6, 1.2, 1.7] {
        world.fill_box([x0, y0, z, x1, y1, z + 0.1], wood, label);
    }
}

fn counter(world: &mut VoxelWorld, [x0, y0, x1, y1]: [f64; 4], body: u8, _: u8, label: u16) {
    world.fill_box([x0, y0, 0.0, x1, y1, 0.9], body, label);
}

const WOODS: &[&str] = &["brown wood", "white wood"];
const FABRICS: &[&str] = &["blue fabric", "red fabric", "green fabric", "yellow fabric"];

fn pieces(kind: RoomKind) -> Vec<Piece> {
    let p = |name, size, build: fn(&mut VoxelWorld, [f64; 4], u8, u8, u16), main, second| Piece {
        name,
        size,
        build,
        main,
        second,
    };
    let table_piece = p("table", [1.2, 0.8], table, WOODS, "black metal");
    let chair_piece = p("chair", [0.45, 0.45], chair, WOODS, "black metal");
    let shelf_piece = p("shelf", [0.9, 0.35], shelf, WOODS, "brown wood");
    match kind {
        RoomKind::Kitchen => vec![
            p("counter", [1.6, 0.6], counter, &["white wood", "grey stone"], ""),
            table_piece,
            chair_piece,
        ],
        RoomKind::Bedroom => vec![p("bed", [1.4, 2.0], bed, FABRICS, "brown wood"), shelf_piece, chair_piece],
        RoomKind::Office => {
            vec![p("desk", [1.4, 0.7], table, WOODS, "black metal"), chair_piece, shelf_piece]
        }
        RoomKind::LivingRoom => vec![
            p("sofa", [2.0, 0.9], sofa, FABRICS, ""),
            p("coffee table", [1.0, 0.6], low_table, WOODS, "black metal"),
            shelf_piece,
        ],
        RoomKind::Bathroom => vec![p("cabinet", [0.8, 0.5], counter, &["white wood"], "")],
        RoomKind::Hallway => vec![p("bench", [1.2, 0.4], low_table, WOODS, "black metal"), shelf_piece],
    }
}

fn overlaps(a: [f64; 4], b: [f64; 4], gap: f64) -> bool {
    a[0] < b[2] + gap && b[0] < a[2] + gap && a[1] < b[3] + gap && b[1] < a[3] + gap
}

fn colour_word(material_name: &str) -> String {
    material_name.split(' ').next().unwrap_or(material_name).to_owned()
}

/// A free spot of `size` (either orientation) inside `inner`, `gap` away from everything taken;
/// it is added to `taken`.
fn place(
    rng: &mut Rng,
    inner: [f64; 4],
    size: [f64; 2],
    gap: f64,
    taken: &mut Vec<[f64; 4]>,
) -> Option<[f64; 4]> {
    for _ in 0..30 {
        let [w, d] = if rng.chance(0.5) { size } else { [size[1], size[0]] };
        if inner[2] - inner[0] < w || inner[3] - inner[1] < d {
            continue;
        }
        let x = rng.range(inner[0], inner[2] - w);
        let y = rng.range(inner[1], inner[3] - d);
        let b = [x, y, x + w, y + d];
        if taken.iter().all(|&t| !overlaps(b, t, gap)) {
            taken.push(b);
            return Some(b);
        }
    }
    None
}

fn furnish(
    world: &mut VoxelWorld,
    rng: &mut Rng,
    c: &IndoorConfig,
    room: usize,
    kind: RoomKind,
    bounds: [f64; 4],
    keep_clear: &[[f64; 4]],
) {
    let margin = c.wall_thickness / 2.0 + 0.05;
    let inner = [bounds[0] + margin, bounds[1] + margin, bounds[2] - margin, bounds[3] - margin];
    let mut taken: Vec<[f64; 4]> = keep_clear.to_vec();
    let pieces = pieces(kind);
    for k in 0..c.furniture_per_room {
        let piece = &pieces[k % pieces.len()];
        let Some(b) = place(rng, inner, piece.size, c.passage, &mut taken) else { continue };
        let main = piece.main[rng.below(piece.main.len() as u64) as usize];
        let second = if piece.second.is_empty() { main } else { piece.second };
        let label = world.add_object(ObjectInfo {
            name: piece.name.to_owned(),
            colour: colour_word(main),
            room: Some(room),
            bounds: [b[0], b[1], 0.0, b[2], b[3], 1.8],
        });
        (piece.build)(world, b, material(main), material(second), label);
    }
    if rng.chance(c.pillar_chance)
        && let Some(b) = place(rng, inner, [0.3, 0.3], c.passage, &mut taken)
    {
        let label = world.add_object(ObjectInfo {
            name: "pillar".into(),
            colour: "grey".into(),
            room: Some(room),
            bounds: [b[0], b[1], 0.0, b[2], b[3], c.wall_height],
        });
        world.fill_box([b[0], b[1], 0.0, b[2], b[3], c.wall_height], material("grey stone"), label);
    }
    for _ in 0..c.clutter_per_room {
        let Some(b) = place(rng, inner, [0.25, 0.25], c.passage, &mut taken) else { continue };
        let name = ["box", "basket", "plant pot"][rng.below(3) as usize];
        let main = ["brown wood", "yellow fabric", "green fabric"][rng.below(3) as usize];
        let top = rng.range(0.15, 0.35);
        let label = world.add_object(ObjectInfo {
            name: name.into(),
            colour: colour_word(main),
            room: Some(room),
            bounds: [b[0], b[1], 0.0, b[2], b[3], top],
        });
        world.fill_box([b[0], b[1], 0.0, b[2], b[3], top], material(main), label);
    }
}
