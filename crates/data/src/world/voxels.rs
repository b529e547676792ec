//! `VoxelWorld`: a dense voxel grid with a material and an object label per voxel, the ground
//! material per column, and the scene's rooms and objects.

use super::material::MaterialId;
use crate::grid::AxisSpec;

/// A named room of an indoor scene.
#[derive(Debug, Clone, PartialEq)]
pub struct Room {
    /// `kitchen`, `bedroom`, ... (see [`super::RoomKind`]).
    pub kind: String,
    /// `[x0, y0, x1, y1]` metres.
    pub bounds: [f64; 4],
}

/// One object of a scene: what it is, its colour word and where it stands.
#[derive(Debug, Clone, PartialEq)]
pub struct ObjectInfo {
    /// `sofa`, `table`, `tree`, ...
    pub name: String,
    /// The colour word of its main material (`blue`, `brown`, ...).
    pub colour: String,
    /// Index into the world's rooms, when it stands in one.
    pub room: Option<usize>,
    /// `[x0, y0, z0, x1, y1, z1]` metres.
    pub bounds: [f64; 6],
}

/// A dense voxel world over `[x.min, x.max) × [y.min, y.max) × [0, z.max)`.
#[derive(Debug, Clone, PartialEq)]
pub struct VoxelWorld {
    pub x: AxisSpec,
    pub y: AxisSpec,
    pub z: AxisSpec,
    /// Material per voxel (0 = empty), index `(z · ny + y) · nx + x`.
    materials: Vec<MaterialId>,
    /// Object label per voxel: 0 = none, `k` = `objects[k - 1]`.
    labels: Vec<u16>,
    /// Ground material per column, index `y · nx + x`.
    ground: Vec<MaterialId>,
    /// Height of a ceiling plane over the whole world, metres (indoor scenes).
    pub ceiling: Option<f64>,
    pub rooms: Vec<Room>,
    pub objects: Vec<ObjectInfo>,
}

impl VoxelWorld {
    /// An empty world; `ground` is the material of every ground cell.
    pub fn new(x: AxisSpec, y: AxisSpec, z: AxisSpec, ground: MaterialId) -> Self {
        let (nx, ny, nz) = (x.cells(), y.cells(), z.cells());
        Self {
            x,
            y,
            z,
            materials: vec![0; nx * ny * nz],
            labels: vec![0; nx * ny * nz],
            ground: vec![ground; nx * ny],
            ceiling: None,
            rooms: Vec::new(),
            objects: Vec::new(),
        }
    }

    /// `(nx, ny, nz)`.
    pub fn dims(&self) -> (usize, usize, usize) {
        (self.x.cells(), self.y.cells(), self.z.cells())
    }

    fn index(&self, ix: usize, iy: usize, iz: usize) -> usize {
        let (nx, ny, _) = self.dims();
        (iz * ny + iy) * nx + ix
    }

    /// Material of voxel `(ix, iy, iz)`, 0 outside the world.
    pub fn material(&self, ix: isize, iy: isize, iz: isize) -> MaterialId {
        let (nx, ny, nz) = self.dims();
        if ix < 0 || iy < 0 || iz < 0 || ix as usize >= nx || iy as usize >= ny || iz as usize >= nz {
            return 0;
        }
        self.materials[self.index(ix as usize, iy as usize, iz as usize)]
    }

    /// Object label of voxel `(ix, iy, iz)` (0 = none).
    pub fn label(&self, ix: usize, iy: usize, iz: usize) -> u16 {
        self.labels[self.index(ix, iy, iz)]
    }

    /// Ground material of column `(ix, iy)`.
    pub fn ground(&self, ix: usize, iy: usize) -> MaterialId {
        self.ground[iy * self.x.cells() + ix]
    }

    /// Whether the world point `(x, y, z)` lies in an occupied voxel.
    pub fn occupied_at(&self, x: f64, y: f64, z: f64) -> bool {
        match (self.x.cell_of(x), self.y.cell_of(y), self.z.cell_of(z)) {
            (Some(ix), Some(iy), Some(iz)) => self.materials[self.index(ix, iy, iz)] != 0,
            _ => false,
        }
    }

    /// Voxel index ranges covering the metric box `[x0, x1) × [y0, y1) × [z0, z1)` (voxels whose
    /// centres lie inside it), clipped to the world.
    fn cell_range(axis: &AxisSpec, lo: f64, hi: f64) -> std::ops::Range<usize> {
        let first = ((lo - axis.min) / axis.resolution - 0.5).ceil().max(0.0) as usize;
        let last = ((hi - axis.min) / axis.resolution - 0.5).ceil().max(0.0) as usize;
        first.min(axis.cells())..last.min(axis.cells())
    }

    /// Fills the box `[x0, x1) × [y0, y1) × [z0, z1)` (metres) with `material`, labelled
    /// `label` (0 = none). Voxels count as inside when their centres are.
    pub fn fill_box(&mut self, b: [f64; 6], material: MaterialId, label: u16) {
        let [x0, y0, z0, x1, y1, z1] = b;
        let (xs, ys, zs) = (
            Self::cell_range(&self.x, x0, x1),
            Self::cell_range(&self.y, y0, y1),
            Self::cell_range(&self.z, z0, z1),
        );
        for iz in zs {
            for iy in ys.clone() {
                for ix in xs.clone() {
                    let i = self.index(ix, iy, iz);
                    self.materials[i] = material;
                    self.labels[i] = label;
                }
            }
        }
    }

    /// Sets the ground material under `[x0, y0, x1, y1]`.
    pub fn paint_ground(&mut self, b: [f64; 4], material: MaterialId) {
        let nx = self.x.cells();
        for iy in Self::cell_range(&self.y, b[1], b[3]) {
            for ix in Self::cell_range(&self.x, b[0], b[2]) {
                self.ground[iy * nx + ix] = material;
            }
        }
    }

    /// Adds an object record and returns its label.
    pub fn add_object(&mut self, object: ObjectInfo) -> u16 {
        self.objects.push(object);
        self.objects.len() as u16
    }

    /// The raw material array (for hashing and byte-level determinism checks).
    pub fn materials(&self) -> &[MaterialId] {
        &self.materials
    }
}
