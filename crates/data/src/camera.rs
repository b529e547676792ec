//! `CameraSpec`: a pinhole camera mounted on the robot (intrinsics, mounting pose, image size).
//!
//! Frames: the camera *body* frame is REP-103 like the robot's (x forward along the optical axis,
//! y left, z up); its pose relative to the robot is `R = Rz(yaw) · Ry(pitch) · Rx(roll)` and a
//! translation. Positive pitch tilts the camera down. Pixel coordinates `(u, v)` grow right and
//! down; the centre of pixel `(i, j)` is at `(i + 0.5, j + 0.5)`, so a centred principal point is
//! `(width / 2, height / 2)`.

use serde::{Deserialize, Serialize};

use crate::config::{Invalid, Validate, require_finite, require_positive};

/// Largest accepted image side in pixels.
pub const MAX_IMAGE_SIDE: u32 = 8192;

/// Pose of a camera in the robot frame: position in metres, orientation in radians.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraMount {
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub yaw: f64,
    pub pitch: f64,
    #[serde(default)]
    pub roll: f64,
}

impl CameraMount {
    /// Rotation matrix (row-major) from the camera body frame to the robot frame.
    fn rotation(&self) -> [[f64; 3]; 3] {
        let (sy, cy) = self.yaw.sin_cos();
        let (sp, cp) = self.pitch.sin_cos();
        let (sr, cr) = self.roll.sin_cos();
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    }
}

/// A pinhole camera: image size in pixels, focal lengths and principal point in pixels.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraSpec {
    /// Unique name among a robot's cameras (`front`, `left`, ...); frame files carry it.
    pub name: String,
    pub width: u32,
    pub height: u32,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    pub mount: CameraMount,
}

impl Default for CameraSpec {
    /// One forward camera, 128 × 128 pixels, 90° horizontal field of view, 0.5 m above the floor.
    fn default() -> Self {
        Self::from_hfov(
            "front",
            128,
            128,
            90f64.to_radians(),
            CameraMount { z: 0.5, ..CameraMount::default() },
        )
    }
}

impl CameraSpec {
    /// Square pixels, centred principal point, horizontal field of view `hfov` in radians.
    pub fn from_hfov(name: &str, width: u32, height: u32, hfov: f64, mount: CameraMount) -> Self {
        let f = f64::from(width) / 2.0 / (hfov / 2.0).tan();
        Self {
            name: name.to_owned(),
            width,
            height,
            fx: f,
            fy: f,
            cx: f64::from(width) / 2.0,
            cy: f64::from(height) / 2.0,
            mount,
        }
    }

    /// Projects a robot-frame point to `[u, v, depth]` (pixels, pixels, metres along the optical
    /// axis); `None` behind the camera. The point may fall outside the image: see
    /// [`CameraSpec::in_image`].
    pub fn project(&self, p: [f64; 3]) -> Option<[f64; 3]> {
        let r = self.mount.rotation();
        let d = [p[0] - self.mount.x, p[1] - self.mount.y, p[2] - self.mount.z];
        // Body coordinates: Rᵀ · d.
        let body: [f64; 3] = std::array::from_fn(|i| r[0][i] * d[0] + r[1][i] * d[1] + r[2][i] * d[2]);
        let depth = body[0];
        if depth <= 0.0 {
            return None;
        }
        Some([self.cx - self.fx * body[1] / depth, self.cy - self.fy * body[2] / depth, depth])
    }

    /// Whether pixel coordinates `(u, v)` lie inside the image.
    pub fn in_image(&self, u: f64, v: f64) -> bool {
        (0.0..f64::from(self.width)).contains(&u) && (0.0..f64::from(self.height)).contains(&v)
    }

    /// Camera centre in the robot frame, metres.
    pub fn origin(&self) -> [f64; 3] {
        [self.mount.x, self.mount.y, self.mount.z]
    }

    /// Robot-frame direction of the ray through pixel coordinates `(u, v)`, scaled so that its
    /// component along the optical axis is 1 (multiply by a depth to get the point).
    pub fn ray(&self, u: f64, v: f64) -> [f64; 3] {
        let body = [1.0, -(u - self.cx) / self.fx, -(v - self.cy) / self.fy];
        let r = self.mount.rotation();
        std::array::from_fn(|i| r[i][0] * body[0] + r[i][1] * body[1] + r[i][2] * body[2])
    }
}

impl Validate for CameraSpec {
    fn validate(&self) -> Result<(), Invalid> {
        if self.name.is_empty()
            || !self.name.chars().all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
        {
            return Err(Invalid::new(
                "name",
                format!("expected a non-empty [A-Za-z0-9_-] name, got {:?}", self.name),
            ));
        }
        for (key, side) in [("width", self.width), ("height", self.height)] {
            if side == 0 || side > MAX_IMAGE_SIDE {
                return Err(Invalid::new(key, format!("expected 1..={MAX_IMAGE_SIDE} pixels, got {side}")));
            }
        }
        require_positive("fx", self.fx)?;
        require_positive("fy", self.fy)?;
        require_finite("cx", self.cx)?;
        require_finite("cy", self.cy)?;
        let m = &self.mount;
        for (key, v) in
            [("x", m.x), ("y", m.y), ("z", m.z), ("yaw", m.yaw), ("pitch", m.pitch), ("roll", m.roll)]
        {
            require_finite(key, v).map_err(|e| e.within("mount"))?;
        }
        Ok(())
    }
}

/// Validates a robot's camera list: at least one camera, each valid, names unique.
pub fn validate_cameras(cameras: &[CameraSpec]) -> Result<(), Invalid> {
    if cameras.is_empty() {
        return Err(Invalid::new("cameras", "expected at least one camera"));
    }
    for (i, camera) in cameras.iter().enumerate() {
        camera.validate().map_err(|e| e.within(&format!("cameras[{i}]")))?;
        if cameras[..i].iter().any(|c| c.name == camera.name) {
            return Err(Invalid::new(
                format!("cameras[{i}].name"),
                format!("duplicate camera name {:?}", camera.name),
            ));
        }
    }
    Ok(())
}
