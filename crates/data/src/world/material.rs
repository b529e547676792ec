//! Materials: what a voxel or a ground cell is made of, its colour and texture strength.

/// Index into [`MATERIALS`]; 0 is empty space.
pub type MaterialId = u8;

/// A surface material.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Material {
    pub name: &'static str,
    /// Base colour, linear 0..1 RGB.
    pub rgb: [f32; 3],
    /// Amplitude of the per-voxel brightness noise (0 = flat colour).
    pub texture: f32,
}

const fn m(name: &'static str, r: f32, g: f32, b: f32, texture: f32) -> Material {
    Material { name, rgb: [r, g, b], texture }
}

/// Every material, indexed by [`MaterialId`]. Names double as colour words in instructions.
pub const MATERIALS: [Material; 25] = [
    m("empty", 0.0, 0.0, 0.0, 0.0),
    m("white wall", 0.85, 0.84, 0.80, 0.04),
    m("beige wall", 0.80, 0.72, 0.58, 0.05),
    m("grey wall", 0.60, 0.62, 0.64, 0.05),
    m("wood floor", 0.55, 0.38, 0.22, 0.12),
    m("tile floor", 0.75, 0.75, 0.72, 0.08),
    m("carpet", 0.35, 0.33, 0.45, 0.10),
    m("brown wood", 0.45, 0.28, 0.15, 0.10),
    m("white wood", 0.88, 0.86, 0.82, 0.05),
    m("black metal", 0.12, 0.12, 0.13, 0.04),
    m("blue fabric", 0.15, 0.25, 0.65, 0.10),
    m("red fabric", 0.70, 0.15, 0.12, 0.10),
    m("green fabric", 0.20, 0.50, 0.25, 0.10),
    m("yellow fabric", 0.85, 0.72, 0.20, 0.10),
    m("grey stone", 0.50, 0.50, 0.50, 0.15),
    m("asphalt", 0.22, 0.22, 0.24, 0.10),
    m("sidewalk", 0.62, 0.60, 0.56, 0.10),
    m("crossing paint", 0.92, 0.92, 0.90, 0.03),
    m("brick", 0.62, 0.30, 0.22, 0.15),
    m("glass", 0.45, 0.60, 0.70, 0.03),
    m("tree bark", 0.32, 0.22, 0.14, 0.15),
    m("leaves", 0.18, 0.45, 0.16, 0.25),
    m("car paint", 0.65, 0.10, 0.10, 0.04),
    m("clothing", 0.25, 0.30, 0.55, 0.12),
    // Road surface between crossing stripes: looks like asphalt, but pedestrians may use it.
    m("crossing asphalt", 0.22, 0.22, 0.24, 0.10),
];

/// The id of the material called `name`; panics on an unknown name (a programming error).
pub fn material(name: &str) -> MaterialId {
    MATERIALS.iter().position(|m| m.name == name).unwrap_or_else(|| panic!("no material {name:?}"))
        as MaterialId
}
