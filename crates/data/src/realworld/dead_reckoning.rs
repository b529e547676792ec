//! Dead reckoning from low-cost sensors, as the paper's appendix reconstructs FrodoBots-2K
//! trajectories: linear velocity from wheel encoders, stationary intervals detected and used as
//! zero-velocity updates, magnetometer hard-iron calibration and heading, a Kalman filter on
//! `[yaw, yaw_rate]` with an RTS smoother, and integration of the smoothed heading and the
//! regularised speed into a 2D trajectory.
//!
//! Input CSV (header required; one sample per line, times strictly increasing):
//!
//! ```text
//! time,left_ticks,right_ticks,mag_x,mag_y,gyro_z
//! 0.00,0,0,0.21,-0.03,
//! 0.05,12,12,0.21,-0.02,0.01
//! ```
//!
//! `time` in seconds; `left_ticks`, `right_ticks` cumulative wheel-encoder counts; `mag_x`,
//! `mag_y` the horizontal magnetic field in the robot frame (any unit); `gyro_z` the yaw rate in
//! rad/s, optional (the column may be absent or a cell empty). Yaw is measured from the
//! magnetic field's direction, counter-clockwise.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::yaw_filter::{YawFilter, YawFilterConfig};
use crate::pose::{Pose2, wrap_angle};

/// One sensor reading.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SensorSample {
    pub time: f64,
    pub left_ticks: f64,
    pub right_ticks: f64,
    pub mag: [f64; 2],
    pub gyro_z: Option<f64>,
}

/// A whole log, checked: at least two samples, finite values, strictly increasing times.
#[derive(Debug, Clone, PartialEq)]
pub struct SensorLog {
    pub samples: Vec<SensorSample>,
}

#[derive(Debug, thiserror::Error)]
pub enum DeadReckoningError {
    #[error("{}: line {line}: {message}", path.display())]
    Line { path: PathBuf, line: usize, message: String },
    #[error("{}: {message}", path.display())]
    File { path: PathBuf, message: String },
    #[error("sample {index}: {message}")]
    Sample { index: usize, message: String },
    #[error("{0}")]
    Log(String),
}

impl SensorLog {
    /// Checks samples (finite, times strictly increasing, at least two) and wraps them.
    pub fn new(samples: Vec<SensorSample>) -> Result<Self, DeadReckoningError> {
        if samples.len() < 2 {
            return Err(DeadReckoningError::Log(format!("need at least 2 samples, got {}", samples.len())));
        }
        for (index, s) in samples.iter().enumerate() {
            let values = [s.time, s.left_ticks, s.right_ticks, s.mag[0], s.mag[1], s.gyro_z.unwrap_or(0.0)];
            if values.iter().any(|v| !v.is_finite()) {
                return Err(DeadReckoningError::Sample { index, message: format!("not finite: {s:?}") });
            }
            if index > 0 && s.time <= samples[index - 1].time {
                return Err(DeadReckoningError::Sample {
                    index,
                    message: format!(
                        "time {} does not increase (previous {})",
                        s.time,
                        samples[index - 1].time
                    ),
                });
            }
        }
        Ok(Self { samples })
    }
}

/// Parses the CSV format of the module docs; `origin` names the file in errors.
pub fn parse_sensor_csv(text: &str, origin: &Path) -> Result<SensorLog, DeadReckoningError> {
    let mut lines = text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty());
    let Some((_, header)) = lines.next() else {
        return Err(DeadReckoningError::File { path: origin.to_owned(), message: "is empty".into() });
    };
    let columns: Vec<&str> = header.split(',').map(str::trim).collect();
    let required = ["time", "left_ticks", "right_ticks", "mag_x", "mag_y"];
    let index_of = |name: &str| columns.iter().position(|c| *c == name);
    let mut at = [0usize; 5];
    for (slot, name) in at.iter_mut().zip(required) {
        *slot = index_of(name).ok_or_else(|| DeadReckoningError::Line {
            path: origin.to_owned(),
            line: 1,
            message: format!("header {header:?} has no column `{name}` (expected {})", required.join(",")),
        })?;
    }
    let gyro = index_of("gyro_z");
    let mut samples = Vec::new();
    for (i, line) in lines {
        let err =
            |message: String| DeadReckoningError::Line { path: origin.to_owned(), line: i + 1, message };
        let cells: Vec<&str> = line.split(',').map(str::trim).collect();
        if cells.len() != columns.len() {
            return Err(err(format!("{} cells, the header has {}", cells.len(), columns.len())));
        }
        let number =
            |c: usize| {
                cells[c].parse::<f64>().ok().filter(|v| v.is_finite()).ok_or_else(|| {
                    err(format!("`{}` is {:?}; expected a finite number", columns[c], cells[c]))
                })
            };
        let gyro_z = match gyro {
            Some(c) if !cells[c].is_empty() => Some(number(c)?),
            _ => None,
        };
        samples.push(SensorSample {
            time: number(at[0])?,
            left_ticks: number(at[1])?,
            right_ticks: number(at[2])?,
            mag: [number(at[3])?, number(at[4])?],
            gyro_z,
        });
        if samples.len() > 1 && samples[samples.len() - 1].time <= samples[samples.len() - 2].time {
            return Err(err("time does not increase".into()));
        }
    }
    SensorLog::new(samples)
        .map_err(|e| DeadReckoningError::File { path: origin.to_owned(), message: e.to_string() })
}

/// Everything the reconstruction needs to know about the robot and its sensors.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DeadReckoningConfig {
    /// Encoder ticks per metre of wheel travel.
    pub ticks_per_metre: f64,
    /// Distance between the wheels, metres (for the raw wheel-odometry heading).
    pub track_width: f64,
    /// Stationary when the encoder speed stays below this (m/s) ...
    pub stationary_speed: f64,
    /// ... and the gyro, if present, below this (rad/s) ...
    pub stationary_rate: f64,
    /// ... for at least this many consecutive samples.
    pub stationary_samples: usize,
    /// Samples in the moving average that regularises the speed.
    pub speed_window: usize,
    /// Kalman filter noise: angular acceleration density (rad²/s³), magnetometer yaw, gyro and
    /// ZUPT variances.
    pub q: f64,
    pub r_yaw: f64,
    pub r_rate: f64,
    pub r_zupt: f64,
}

impl crate::config::Validate for DeadReckoningConfig {
    fn validate(&self) -> Result<(), crate::config::Invalid> {
        use crate::config::require_positive_all;
        require_positive_all(&[
            ("ticks_per_metre", self.ticks_per_metre),
            ("track_width", self.track_width),
            ("stationary_speed", self.stationary_speed),
            ("stationary_rate", self.stationary_rate),
            ("q", self.q),
            ("r_yaw", self.r_yaw),
            ("r_rate", self.r_rate),
            ("r_zupt", self.r_zupt),
        ])?;
        if self.stationary_samples == 0 || self.speed_window == 0 {
            return Err(crate::config::Invalid::new(
                "stationary_samples",
                "sample counts must be at least 1",
            ));
        }
        Ok(())
    }
}

impl Default for DeadReckoningConfig {
    fn default() -> Self {
        Self {
            ticks_per_metre: 1000.0,
            track_width: 0.3,
            stationary_speed: 0.02,
            stationary_rate: 0.05,
            stationary_samples: 5,
            speed_window: 5,
            q: 0.5,
            r_yaw: 0.1 * 0.1,
            r_rate: 0.02 * 0.02,
            r_zupt: 1e-4,
        }
    }
}

/// A reconstructed log: three trajectories of the same length as the log, starting at the
/// origin, in a frame whose x axis points along the magnetic field.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Reconstruction {
    pub times: Vec<f64>,
    /// Wheel odometry alone: encoder speed, heading from the wheels' difference.
    pub raw: Vec<Pose2>,
    /// Encoder speed with the Kalman-filtered heading (forward pass only).
    pub filtered: Vec<Pose2>,
    /// Regularised speed with the RTS-smoothed heading: the result.
    pub smoothed: Vec<Pose2>,
    /// Samples detected as stationary (ZUPT applied).
    pub stationary: Vec<bool>,
    /// The fitted magnetometer hard-iron offset.
    pub hard_iron: [f64; 2],
}

/// Least-squares circle fit (algebraic, Kåsa) to magnetometer readings: the hard-iron offset is
/// the circle's centre. `None` when the readings do not span a circle (fewer than three, or
/// collinear).
pub fn calibrate_hard_iron(mag: &[[f64; 2]]) -> Option<[f64; 2]> {
    // Minimise Σ (x² + y² + D x + E y + F)²: normal equations A [D, E, F]ᵀ = b.
    let mut a = [[0.0f64; 3]; 3];
    let mut b = [0.0f64; 3];
    for &[x, y] in mag {
        let row = [x, y, 1.0];
        let rhs = -(x * x + y * y);
        for i in 0..3 {
            for j in 0..3 {
                a[i][j] += row[i] * row[j];
            }
            b[i] += row[i] * rhs;
        }
    }
    let det = |m: &[[f64; 3]; 3]| {
        m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1]) - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
            + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
    };
    let d = det(&a);
    let scale = a[2][2].max(1.0).powi(3);
    if mag.len() < 3 || d.abs() < 1e-12 * scale {
        return None;
    }
    let solve = |col: usize| {
        let mut m = a;
        for (row, value) in m.iter_mut().zip(b) {
            row[col] = value;
        }
        det(&m) / d
    };
    Some([-solve(0) / 2.0, -solve(1) / 2.0])
}

/// Runs the whole pipeline on a checked log.
pub fn reconstruct(
    log: &SensorLog,
    config: &DeadReckoningConfig,
) -> Result<Reconstruction, DeadReckoningError> {
    let s = &log.samples;
    let n = s.len();
    let times: Vec<f64> = s.iter().map(|x| x.time).collect();
    let mags: Vec<[f64; 2]> = s.iter().map(|x| x.mag).collect();
    let hard_iron = calibrate_hard_iron(&mags).ok_or_else(|| {
        DeadReckoningError::Log(
            "magnetometer readings do not span a circle: the robot never turned enough".into(),
        )
    })?;
    // Heading from the calibrated field: the field turns clockwise in the robot frame as the
    // robot turns counter-clockwise.
    let mag_yaw: Vec<f64> =
        mags.iter().map(|m| wrap_angle(-(m[1] - hard_iron[1]).atan2(m[0] - hard_iron[0]))).collect();
    // Encoder speed over each interval (into sample k).
    let speed: Vec<f64> = (0..n)
        .map(|k| {
            if k == 0 {
                return 0.0;
            }
            let ticks =
                ((s[k].left_ticks - s[k - 1].left_ticks) + (s[k].right_ticks - s[k - 1].right_ticks)) / 2.0;
            ticks / config.ticks_per_metre / (times[k] - times[k - 1])
        })
        .collect();
    let stationary = detect_stationary(s, &speed, config);
    let regularised: Vec<f64> = (0..n)
        .map(|k| {
            if stationary[k] {
                return 0.0;
            }
            let half = config.speed_window / 2;
            let window = &speed[k.saturating_sub(half)..(k + half + 1).min(n)];
            window.iter().sum::<f64>() / window.len() as f64
        })
        .collect();
    let filter_config =
        YawFilterConfig { q: config.q, r_yaw: config.r_yaw, r_rate: config.r_rate, r_zupt: config.r_zupt };
    let yaw: Vec<Option<f64>> = mag_yaw.iter().map(|&y| Some(y)).collect();
    let rate: Vec<Option<f64>> = s.iter().map(|x| x.gyro_z).collect();
    let filter = YawFilter::run(
        filter_config,
        &times,
        &yaw,
        &rate,
        &stationary,
        [mag_yaw[0], 0.0],
        [[4.0 * config.r_yaw, 0.0], [0.0, 1.0]],
    );
    let filtered_yaw: Vec<f64> = filter.filtered.iter().map(|e| e.x[0]).collect();
    let smoothed_yaw: Vec<f64> = filter.smooth().iter().map(|e| e.x[0]).collect();
    // Raw wheel odometry: heading from the wheels' difference, starting at the first field heading.
    let mut raw_yaw = vec![mag_yaw[0]; n];
    for k in 1..n {
        let turn = ((s[k].right_ticks - s[k - 1].right_ticks) - (s[k].left_ticks - s[k - 1].left_ticks))
            / config.ticks_per_metre
            / config.track_width;
        raw_yaw[k] = wrap_angle(raw_yaw[k - 1] + turn);
    }
    Ok(Reconstruction {
        raw: integrate(&times, &speed, &raw_yaw),
        filtered: integrate(&times, &speed, &filtered_yaw),
        smoothed: integrate(&times, &regularised, &smoothed_yaw),
        times,
        stationary,
        hard_iron,
    })
}

/// Stationary samples: runs of at least `stationary_samples` with low encoder speed (and low
/// gyro rate where there is a gyro).
fn detect_stationary(s: &[SensorSample], speed: &[f64], config: &DeadReckoningConfig) -> Vec<bool> {
    let still: Vec<bool> = (0..s.len())
        .map(|k| {
            speed[k].abs() < config.stationary_speed
                && s[k].gyro_z.is_none_or(|g| g.abs() < config.stationary_rate)
        })
        .collect();
    let mut out = vec![false; s.len()];
    let mut k = 0;
    while k < still.len() {
        if !still[k] {
            k += 1;
            continue;
        }
        let end = (k..still.len()).find(|&j| !still[j]).unwrap_or(still.len());
        if end - k >= config.stationary_samples {
            out[k..end].iter_mut().for_each(|v| *v = true);
        }
        k = end;
    }
    out
}

/// Integrates speed (into each sample) along the heading, with the mid-interval heading.
fn integrate(times: &[f64], speed: &[f64], yaw: &[f64]) -> Vec<Pose2> {
    let mut poses = vec![Pose2::new(0.0, 0.0, yaw[0])];
    for k in 1..times.len() {
        let mid = yaw[k - 1] + wrap_angle(yaw[k] - yaw[k - 1]) / 2.0;
        let d = speed[k] * (times[k] - times[k - 1]);
        let last = poses[k - 1];
        poses.push(Pose2::new(last.x + d * mid.cos(), last.y + d * mid.sin(), yaw[k]));
    }
    poses
}
