//! The CPU renderer: pinhole cameras ray-marched through the voxel world with a 3D DDA, lambert
//! shading from a fixed light, per-material texture noise, distance fog, the ground and ceiling
//! planes, and pedestrians as vertical cylinders. RGB and depth; rows in parallel (rayon).

use image::RgbImage;
use rayon::prelude::*;

use super::annotate::Person;
use super::material::{MATERIALS, material};
use super::voxels::VoxelWorld;
use crate::camera::CameraSpec;
use crate::pose::Pose2;

/// What the renderer produces for one camera.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    pub rgb: RgbImage,
    /// Depth along the optical axis per pixel, metres, row-major; `f32::INFINITY` where the ray
    /// hits nothing within the render distance.
    pub depth: Vec<f32>,
}

/// Farthest surface rendered, metres.
const MAX_DISTANCE: f64 = 40.0;
/// Fog reaches 63 % at this distance, metres.
const FOG_DISTANCE: f64 = 25.0;
const FOG: [f32; 3] = [0.78, 0.80, 0.84];
const SKY: [f32; 3] = [0.55, 0.70, 0.90];
const AMBIENT: f32 = 0.45;
/// Direction towards the light (normalised at use).
const LIGHT: [f64; 3] = [0.45, 0.3, 0.85];

/// A surface hit: distance along the ray (optical-axis units), colour and unit normal.
struct Hit {
    t: f64,
    rgb: [f32; 3],
    normal: [f64; 3],
    /// Brightness noise seed and amplitude.
    noise: (u64, f32),
}

fn hash(a: i64, b: i64, c: i64, m: u64) -> u64 {
    let mut x = (a as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ (b as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F)
        ^ (c as u64).wrapping_mul(0x1656_67B1_9E37_79F9)
        ^ m.wrapping_mul(0x27D4_EB2F_1656_67C5);
    x ^= x >> 31;
    x = x.wrapping_mul(0xBF58_476D_1CE4_E5B9);
    x ^ (x >> 29)
}

/// Renders what `camera`, mounted on a robot at `robot` (on the ground), sees of `world` and
/// the `persons` in it.
pub fn render(world: &VoxelWorld, camera: &CameraSpec, robot: &Pose2, persons: &[Person]) -> Frame {
    let (w, h) = (camera.width as usize, camera.height as usize);
    let [mx, my, mz] = camera.origin();
    let [ox, oy] = robot.transform_point([mx, my]);
    let origin = [ox, oy, mz];
    let (s, c) = robot.yaw.sin_cos();
    let mut rgb = vec![0u8; w * h * 3];
    let mut depth = vec![f32::INFINITY; w * h];
    rgb.par_chunks_mut(w * 3).zip(depth.par_chunks_mut(w)).enumerate().for_each(|(row, (pixels, depths))| {
        for col in 0..w {
            let r = camera.ray(col as f64 + 0.5, row as f64 + 0.5);
            let dir = [c * r[0] - s * r[1], s * r[0] + c * r[1], r[2]];
            let (colour, t) = trace(world, persons, origin, dir);
            pixels[col * 3..col * 3 + 3]
                .copy_from_slice(&colour.map(|v| (v.clamp(0.0, 1.0) * 255.0).round() as u8));
            if let Some(t) = t {
                depths[col] = t as f32;
            }
        }
    });
    Frame { rgb: RgbImage::from_raw(w as u32, h as u32, rgb).expect("buffer sized from the camera"), depth }
}

/// Colour along one ray and the distance of the surface hit, if any.
fn trace(world: &VoxelWorld, persons: &[Person], o: [f64; 3], d: [f64; 3]) -> ([f32; 3], Option<f64>) {
    let mut best = march(world, o, d);
    for (k, p) in persons.iter().enumerate() {
        if let Some(hit) = person_hit(p, k, o, d)
            && best.as_ref().is_none_or(|b| hit.t < b.t)
        {
            best = Some(hit);
        }
    }
    let length = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
    let Some(hit) = best else { return (if world.ceiling.is_some() { FOG } else { SKY }, None) };
    let l = LIGHT;
    let ln = (l[0] * l[0] + l[1] * l[1] + l[2] * l[2]).sqrt();
    let lambert = ((hit.normal[0] * l[0] + hit.normal[1] * l[1] + hit.normal[2] * l[2]) / ln).max(0.0) as f32;
    let noise = (hit.noise.0 >> 11) as f32 / (1u64 << 53) as f32 * 2.0 - 1.0;
    let shade = (AMBIENT + (1.0 - AMBIENT) * lambert) * (1.0 + hit.noise.1 * noise);
    let fog = 1.0 - (-(hit.t * length) / FOG_DISTANCE).exp() as f32;
    let colour = std::array::from_fn(|i| hit.rgb[i] * shade * (1.0 - fog) + FOG[i] * fog);
    (colour, Some(hit.t))
}

/// First voxel, ground or ceiling the ray `o + t·d` meets (3D DDA, Amanatides & Woo).
fn march(world: &VoxelWorld, o: [f64; 3], d: [f64; 3]) -> Option<Hit> {
    let axes = [&world.x, &world.y, &world.z];
    let length = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
    let mut t_end = MAX_DISTANCE / length;
    let mut plane: Option<Hit> = None;
    if d[2] < 0.0 {
        let t = -o[2] / d[2];
        if t < t_end {
            t_end = t;
            let (x, y) = (o[0] + t * d[0], o[1] + t * d[1]);
            if let (Some(ix), Some(iy)) = (world.x.cell_of(x), world.y.cell_of(y)) {
                let m = MATERIALS[world.ground(ix, iy) as usize];
                let seed = hash(ix as i64, iy as i64, -1, world.ground(ix, iy) as u64);
                plane = Some(Hit { t, rgb: m.rgb, normal: [0.0, 0.0, 1.0], noise: (seed, m.texture) });
            } else {
                let m = MATERIALS[material("grey stone") as usize];
                plane = Some(Hit { t, rgb: m.rgb, normal: [0.0, 0.0, 1.0], noise: (0, 0.0) });
            }
        }
    }
    if let Some(height) = world.ceiling
        && d[2] > 0.0
    {
        let t = (height - o[2]) / d[2];
        if t < t_end {
            t_end = t;
            plane = Some(Hit { t, rgb: [0.92, 0.92, 0.90], normal: [0.0, 0.0, -1.0], noise: (0, 0.0) });
        }
    }
    // Enter the voxel box.
    let mut t_in: f64 = 0.0;
    let mut t_out = t_end;
    for a in 0..3 {
        let (lo, hi) = (axes[a].min, axes[a].max);
        if d[a].abs() < 1e-12 {
            if o[a] < lo || o[a] >= hi {
                return plane;
            }
            continue;
        }
        let (t0, t1) = ((lo - o[a]) / d[a], (hi - o[a]) / d[a]);
        t_in = t_in.max(t0.min(t1));
        t_out = t_out.min(t0.max(t1));
    }
    if t_in >= t_out {
        return plane;
    }
    let start = [o[0] + t_in * d[0], o[1] + t_in * d[1], o[2] + t_in * d[2]];
    let mut cell = [0isize; 3];
    let (mut step, mut t_max, mut t_delta) = ([0isize; 3], [f64::INFINITY; 3], [f64::INFINITY; 3]);
    for a in 0..3 {
        let r = axes[a].resolution;
        let n = axes[a].cells() as isize;
        cell[a] = (((start[a] - axes[a].min) / r).floor() as isize).clamp(0, n - 1);
        if d[a] > 1e-12 {
            step[a] = 1;
            t_max[a] = (axes[a].min + (cell[a] + 1) as f64 * r - o[a]) / d[a];
            t_delta[a] = r / d[a];
        } else if d[a] < -1e-12 {
            step[a] = -1;
            t_max[a] = (axes[a].min + cell[a] as f64 * r - o[a]) / d[a];
            t_delta[a] = -r / d[a];
        }
    }
    let (nx, ny, nz) = world.dims();
    let mut t = t_in;
    let mut entered: Option<usize> = None;
    loop {
        if t > t_out {
            return plane;
        }
        let m = world.material(cell[0], cell[1], cell[2]);
        if m != 0 {
            let mat = MATERIALS[m as usize];
            let mut normal = [0.0; 3];
            if let Some(a) = entered {
                normal[a] = -(step[a] as f64);
            } else {
                normal = [-d[0], -d[1], -d[2]].map(|v| v / length);
            }
            let seed = hash(cell[0] as i64, cell[1] as i64, cell[2] as i64, m as u64);
            return Some(Hit { t, rgb: mat.rgb, normal, noise: (seed, mat.texture) });
        }
        let a = if t_max[0] < t_max[1] {
            if t_max[0] < t_max[2] { 0 } else { 2 }
        } else if t_max[1] < t_max[2] {
            1
        } else {
            2
        };
        t = t_max[a];
        t_max[a] += t_delta[a];
        cell[a] += step[a];
        entered = Some(a);
        if cell[a] < 0 || cell[0] >= nx as isize || cell[1] >= ny as isize || cell[2] >= nz as isize {
            return plane;
        }
    }
}

/// The ray's first meeting with the side of a person's cylinder.
fn person_hit(p: &Person, k: usize, o: [f64; 3], d: [f64; 3]) -> Option<Hit> {
    let (fx, fy) = (o[0] - p.position[0], o[1] - p.position[1]);
    let a = d[0] * d[0] + d[1] * d[1];
    if a < 1e-12 {
        return None;
    }
    let b = fx * d[0] + fy * d[1];
    let c = fx * fx + fy * fy - p.radius * p.radius;
    let disc = b * b - a * c;
    if disc < 0.0 {
        return None;
    }
    let t = (-b - disc.sqrt()) / a;
    let z = o[2] + t * d[2];
    if t <= 0.0 || !(0.0..p.height).contains(&z) {
        return None;
    }
    let (hx, hy) = (fx + t * d[0], fy + t * d[1]);
    let n = (hx * hx + hy * hy).sqrt().max(1e-12);
    let m = MATERIALS[material("clothing") as usize];
    // Head and skin above the shoulders, a per-person tint below.
    let tint = [0.8 + 0.4 * ((k * 37) % 5) as f32 / 5.0, 1.0, 1.2 - 0.4 * ((k * 53) % 5) as f32 / 5.0];
    let rgb =
        if z > p.height - 0.25 { [0.80, 0.62, 0.50] } else { std::array::from_fn(|i| m.rgb[i] * tint[i]) };
    Some(Hit {
        t,
        rgb,
        normal: [hx / n, hy / n, 0.0],
        noise: (hash(k as i64, (z * 10.0) as i64, 7, 3), 0.05),
    })
}
