//! `DataConfig`: what `data generate` makes (`configs/data/*.toml`).

use serde::{Deserialize, Serialize};

use crate::camera::{CameraMount, CameraSpec, validate_cameras};
use crate::config::{Invalid, Validate, require_positive};
use crate::grid::{AxisSpec, GridSpec};
use crate::planner::PlannerConfig;
use crate::world::{IndoorConfig, UrbanConfig};

/// How the ground-truth trajectory of a step is sampled from the executed path.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrajectoryConfig {
    /// `M`.
    pub waypoints: usize,
    /// Arc length between waypoints, metres.
    pub spacing: f64,
}

impl Default for TrajectoryConfig {
    fn default() -> Self {
        Self { waypoints: 8, spacing: 0.25 }
    }
}

/// Pedestrians walking in the scenes.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PedestrianConfig {
    /// Chance that an indoor episode has pedestrians.
    pub indoor_chance: f64,
    /// Pedestrians in an indoor episode that has them.
    pub indoor_count: usize,
    /// Pedestrians in every urban episode.
    pub urban_count: usize,
    /// Walking speed range, m/s.
    pub speed: [f64; 2],
    pub radius: f64,
    pub height: f64,
}

impl Default for PedestrianConfig {
    fn default() -> Self {
        Self {
            indoor_chance: 0.3,
            indoor_count: 1,
            urban_count: 4,
            speed: [0.4, 0.9],
            radius: 0.25,
            height: 1.7,
        }
    }
}

/// Which tasks indoor episodes get, by weight.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TaskMix {
    pub pointgoal: f64,
    pub vln: f64,
}

impl Default for TaskMix {
    fn default() -> Self {
        Self { pointgoal: 0.5, vln: 0.5 }
    }
}

/// Everything `data generate` needs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DataConfig {
    pub seed: u64,
    pub indoor_scenes: usize,
    pub urban_scenes: usize,
    /// In each scene family, the last `test_scenes` scenes form the test split and the
    /// `val_scenes` before them the validation split; scenes are never shared between splits.
    pub val_scenes: usize,
    pub test_scenes: usize,
    pub episodes_per_scene: usize,
    /// Goals are drawn this far from the start (straight line), metres.
    pub goal_distance: [f64; 2],
    /// Control steps (at the planner's `dt`) between recorded dataset steps; the episode's last
    /// control step (the robot at the goal, a stop label) is always recorded too.
    pub record_every: usize,
    /// Fraction of recorded steps that keep their occupancy label (the rest are unannotated).
    pub annotated_fraction: f64,
    /// QA samples drawn from each episode.
    pub qa_per_episode: usize,
    pub samples_per_shard: u64,
    pub tasks: TaskMix,
    pub trajectory: TrajectoryConfig,
    pub pedestrians: PedestrianConfig,
    pub grid: GridSpec,
    pub cameras: Vec<CameraSpec>,
    pub indoor: IndoorConfig,
    pub urban: UrbanConfig,
    pub planner: PlannerConfig,
}

impl Default for DataConfig {
    fn default() -> Self {
        Self {
            seed: 7,
            indoor_scenes: 6,
            urban_scenes: 3,
            val_scenes: 1,
            test_scenes: 1,
            episodes_per_scene: 4,
            goal_distance: [2.5, 8.0],
            record_every: 5,
            annotated_fraction: 1.0,
            qa_per_episode: 2,
            samples_per_shard: 2048,
            tasks: TaskMix::default(),
            trajectory: TrajectoryConfig::default(),
            pedestrians: PedestrianConfig::default(),
            grid: GridSpec::default(),
            cameras: vec![CameraSpec::default()],
            indoor: IndoorConfig::default(),
            urban: UrbanConfig::default(),
            planner: PlannerConfig::default(),
        }
    }
}

impl DataConfig {
    /// The micro world, for tests and smoke runs: the default scene counts, indoor scenes only,
    /// 6 × 5 m rooms, a 4 × 30 × 20 grid (0.2 m cells, 0.4 m slices) and one 16 × 16 camera.
    pub fn micro() -> Self {
        let mut config = Self {
            urban_scenes: 0,
            grid: GridSpec {
                x: AxisSpec::new(-2.0, 4.0, 0.2),
                y: AxisSpec::new(-2.0, 2.0, 0.2),
                z: AxisSpec::new(0.0, 1.6, 0.4),
            },
            cameras: vec![CameraSpec::from_hfov(
                "front",
                16,
                16,
                1.5,
                CameraMount { z: 0.5, ..Default::default() },
            )],
            ..Self::default()
        };
        config.indoor.width = 6.0;
        config.indoor.depth = 5.0;
        config
    }
}

impl Validate for DataConfig {
    fn validate(&self) -> Result<(), Invalid> {
        if self.indoor_scenes == 0 {
            return Err(Invalid::new("indoor_scenes", "expected at least 1"));
        }
        if self.val_scenes + self.test_scenes >= self.indoor_scenes {
            return Err(Invalid::new(
                "test_scenes",
                "val and test scenes must leave at least one training scene",
            ));
        }
        for (key, n) in [("episodes_per_scene", self.episodes_per_scene), ("record_every", self.record_every)]
        {
            if n == 0 {
                return Err(Invalid::new(key, "expected at least 1"));
            }
        }
        let [lo, hi] = self.goal_distance;
        if !(lo > 0.0 && hi > lo) {
            return Err(Invalid::new(
                "goal_distance",
                format!("expected 0 < min < max, got {:?}", self.goal_distance),
            ));
        }
        if !(0.0..=1.0).contains(&self.annotated_fraction) {
            return Err(Invalid::new("annotated_fraction", "expected a fraction in 0..=1"));
        }
        if self.tasks.pointgoal < 0.0 || self.tasks.vln < 0.0 || self.tasks.pointgoal + self.tasks.vln <= 0.0
        {
            return Err(Invalid::new("tasks", "expected non-negative weights, not all zero"));
        }
        if self.trajectory.waypoints == 0 {
            return Err(Invalid::new("trajectory.waypoints", "expected at least 1"));
        }
        require_positive("trajectory.spacing", self.trajectory.spacing)?;
        let p = &self.pedestrians;
        if !(0.0..=1.0).contains(&p.indoor_chance) {
            return Err(Invalid::new("pedestrians.indoor_chance", "expected a probability in 0..=1"));
        }
        if !(p.speed[0] > 0.0 && p.speed[1] >= p.speed[0]) {
            return Err(Invalid::new("pedestrians.speed", "expected 0 < min <= max"));
        }
        require_positive("pedestrians.radius", p.radius)?;
        require_positive("pedestrians.height", p.height)?;
        self.grid.validate().map_err(|e| e.within("grid"))?;
        validate_cameras(&self.cameras)?;
        self.indoor.validate().map_err(|e| e.within("indoor"))?;
        self.urban.validate().map_err(|e| e.within("urban"))?;
        self.planner.validate().map_err(|e| e.within("planner"))
    }
}
