//! The online A*+VO fusion planner: one episode from a start pose to a goal.
//!
//! Every `K` control steps the robot observes (ray casting into the known map), the roadmap is
//! filtered by the known map and A* re-runs; every step the farthest line-of-sight waypoint of
//! the current A* path is the local goal of the truncated-VO controller, whose command is
//! executed for one control period.

use std::time::{Duration, Instant};

use super::config::PlannerConfig;
use super::crowd::{Crowd, MovingDisc};
use super::distance::clearance;
use super::footprint::Footprint;
use super::known::KnownMap;
use super::map2::Map2;
use super::roadmap::{EdgeRules, Roadmap, segment_min_distance};
use super::vo::{Controller, Decision, Situation, integrate};
use crate::pose::Pose2;
use crate::rng::Rng;

/// A scene prepared for planning: the true traversability map, its distance field and the
/// roadmap's nodes and edges. Shared by all episodes in the scene.
#[derive(Debug, Clone)]
pub struct PlannerMap {
    pub occupied: Map2<bool>,
    /// `D`: metres from each cell to the nearest occupied cell (exact EDT).
    pub clearance: Map2<f64>,
    pub roadmap: Roadmap,
    pub config: PlannerConfig,
    /// Time spent on the distance field and on sampling the roadmap.
    pub setup: (Duration, Duration),
}

/// Whether A* and line of sight use what the robot has seen or the whole true map.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Knowledge {
    /// The paper's planner: the known map, accumulated from observations (unknown = free).
    Observed,
    /// The privileged upper bound: the true map from the start.
    Privileged,
}

/// Why an episode ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Outcome {
    Reached,
    Timeout,
    Stuck,
}

/// One A* result: the control step it was planned at, its waypoints and cost.
#[derive(Debug, Clone, PartialEq)]
pub struct GuidePath {
    pub step: usize,
    pub waypoints: Vec<[f64; 2]>,
    pub cost: f64,
}

/// Wall-clock time per planner phase over an episode.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Profile {
    /// Observations: ray casting and the known map's distance field.
    pub distance_field: Duration,
    /// Roadmap filtering (edge clearances) under the known map.
    pub roadmap: Duration,
    pub astar: Duration,
    /// Local goals and the controller.
    pub vo: Duration,
}

/// An executed episode.
#[derive(Debug, Clone)]
pub struct PlannedEpisode {
    /// Robot poses at the control rate: `poses[i]` at time `i · dt`, `poses[0]` the start.
    pub poses: Vec<Pose2>,
    /// The controller's decision at each step (`decisions[i]` moved `poses[i]` to `poses[i+1]`).
    pub decisions: Vec<Decision>,
    /// The dynamic obstacles at each pose (`obstacles[i]` at time `i · dt`).
    pub obstacles: Vec<Vec<MovingDisc>>,
    /// Every A* path used.
    pub guides: Vec<GuidePath>,
    pub outcome: Outcome,
    /// Smallest gap between the footprint and a static obstacle cell over the episode, metres
    /// (a lower bound: distance to cell centres less half a cell diagonal).
    pub min_static_clearance: f64,
    /// Smallest gap between the footprint and a dynamic obstacle, metres.
    pub min_dynamic_clearance: f64,
    pub profile: Profile,
}

impl PlannedEpisode {
    pub fn duration(&self, dt: f64) -> f64 {
        (self.poses.len() - 1) as f64 * dt
    }
}

impl PlannerMap {
    /// Prepares a scene: `occupied` is the true traversability map (see
    /// [`super::traversability`]); the roadmap is sampled from `seed` over its extent.
    pub fn new(occupied: Map2<bool>, config: PlannerConfig, seed: u64) -> Self {
        let t0 = Instant::now();
        let clearance = clearance(&occupied);
        let t1 = Instant::now();
        let m = &config.roadmap;
        let mut rng = Rng::new(seed);
        let step = occupied.resolution / 2.0;
        let roadmap = Roadmap::sample(occupied.bounds(), m.node_spacing, m.jitter, m.connect_radius, step, &mut rng);
        let setup = (t1 - t0, t1.elapsed());
        Self { occupied, clearance, roadmap, config, setup }
    }

    fn edge_rules(&self) -> EdgeRules {
        let m = &self.config.roadmap;
        EdgeRules {
            clearance: m.edge_clearance,
            penalty: m.clearance_penalty,
            preferred: self.config.preferred_clearance,
            link_radius: m.connect_radius * 1.5,
        }
    }

    /// A* on the full true map: the privileged route and its cost, or `None` when the goal is
    /// unreachable with the edge clearance.
    pub fn privileged_path(&self, start: [f64; 2], goal: [f64; 2]) -> Option<(Vec<[f64; 2]>, f64)> {
        let mut roadmap = self.roadmap.clone();
        roadmap.update_clearance(&self.clearance, None);
        roadmap.plan(start, goal, &self.clearance, &self.edge_rules())
    }

    fn controller(&self) -> Controller {
        Controller {
            robot: self.config.robot,
            config: self.config.controller,
            preferred_clearance: self.config.preferred_clearance,
        }
    }

    /// Smallest gap between the footprint at `pose` and an occupied cell within `limit` metres
    /// (`limit` when there is none), as a lower bound.
    fn static_gap(&self, footprint: &Footprint, pose: &Pose2, limit: f64) -> f64 {
        let centre = self.clearance.at([pose.x, pose.y]).unwrap_or(0.0);
        if centre - footprint.circumscribed_radius() > limit {
            return limit;
        }
        let half_diagonal = self.occupied.resolution * std::f64::consts::FRAC_1_SQRT_2;
        let grown = Footprint { length: footprint.length + 2.0 * limit, width: footprint.width + 2.0 * limit };
        grown
            .overlapping_cells(pose, &self.occupied)
            .filter(|&(ix, iy)| self.occupied.get(ix, iy))
            .map(|(ix, iy)| footprint.distance_to_point(pose, self.occupied.center(ix, iy)) - half_diagonal)
            .fold(limit, f64::min)
    }

    /// Runs one episode from `start` to `goal` among `crowd`. Deterministic for a given map,
    /// crowd and arguments.
    pub fn plan_episode(
        &self,
        start: Pose2,
        goal: [f64; 2],
        crowd: &mut dyn Crowd,
        knowledge: Knowledge,
    ) -> PlannedEpisode {
        let config = &self.config;
        let controller = self.controller();
        let footprint = controller.footprint();
        let rules = self.edge_rules();
        let c = &config.controller;
        let cap = rules.clearance.max(config.preferred_clearance).max(c.line_of_sight_clearance)
            + self.occupied.resolution;
        let mut known = KnownMap::new(&self.occupied, cap);
        let mut roadmap = self.roadmap.clone();
        let mut profile = Profile::default();
        let timed = |slot: &mut Duration, t: Instant| *slot += t.elapsed();
        {
            let t = Instant::now();
            match knowledge {
                Knowledge::Observed => roadmap.update_clearance(known.distance(), None),
                Knowledge::Privileged => roadmap.update_clearance(&self.clearance, None),
            }
            timed(&mut profile.roadmap, t);
        }
        let mut pose = start;
        let mut velocity = super::vo::Command::default();
        let mut episode = PlannedEpisode {
            poses: vec![start],
            decisions: Vec::new(),
            obstacles: vec![crowd.obstacles().to_vec()],
            guides: Vec::new(),
            outcome: Outcome::Timeout,
            min_static_clearance: f64::INFINITY,
            min_dynamic_clearance: f64::INFINITY,
            profile: Profile::default(),
        };
        let mut guide: Vec<[f64; 2]> = vec![[start.x, start.y], goal];
        let mut local_index = 0;
        let (mut best_distance, mut best_time) = (f64::INFINITY, 0.0);
        for step in 0..config.episode.max_steps {
            let to_goal = (goal[0] - pose.x).hypot(goal[1] - pose.y);
            if to_goal <= config.episode.goal_tolerance {
                episode.outcome = Outcome::Reached;
                break;
            }
            let now = step as f64 * c.dt;
            if to_goal < best_distance - config.episode.stuck_progress {
                (best_distance, best_time) = (to_goal, now);
            } else if now - best_time > config.episode.stuck_seconds {
                episode.outcome = Outcome::Stuck;
                break;
            }
            if step % config.known_map.replan_every == 0 {
                if knowledge == Knowledge::Observed {
                    let t = Instant::now();
                    known.observe(&pose, &self.occupied, &config.known_map.field, config.known_map.rays);
                    let changed = known.take_changed();
                    timed(&mut profile.distance_field, t);
                    let t = Instant::now();
                    if let Some([ix0, iy0, ix1, iy1]) = changed {
                        let [x0, y0] = self.occupied.center(ix0, iy0);
                        let [x1, y1] = self.occupied.center(ix1, iy1);
                        roadmap.update_clearance(known.distance(), Some([x0, y0, x1, y1]));
                    }
                    timed(&mut profile.roadmap, t);
                }
                let field = match knowledge {
                    Knowledge::Observed => known.distance(),
                    Knowledge::Privileged => &self.clearance,
                };
                let t = Instant::now();
                if let Some((waypoints, cost)) = roadmap.plan([pose.x, pose.y], goal, field, &rules) {
                    episode.guides.push(GuidePath { step, waypoints: waypoints.clone(), cost });
                    guide = waypoints;
                    local_index = 0;
                }
                timed(&mut profile.astar, t);
            }
            let field = match knowledge {
                Knowledge::Observed => known.distance(),
                Knowledge::Privileged => &self.clearance,
            };
            let t = Instant::now();
            local_index = local_goal(&guide, local_index, &pose, field, c.local_goal_range, c.line_of_sight_clearance);
            let desired = controller.desired(&pose, guide[local_index], goal);
            let situation = Situation {
                pose,
                velocity,
                occupied: &self.occupied,
                clearance: &self.clearance,
                obstacles: crowd.obstacles(),
                desired,
            };
            let decision = controller.choose(&situation);
            timed(&mut profile.vo, t);
            pose = integrate(&pose, &decision.command, c.dt);
            velocity = decision.command;
            crowd.advance(c.dt, &pose, &footprint);
            episode.decisions.push(decision);
            episode.poses.push(pose);
            episode.obstacles.push(crowd.obstacles().to_vec());
            episode.min_static_clearance =
                episode.min_static_clearance.min(self.static_gap(&footprint, &pose, config.preferred_clearance));
            for o in crowd.obstacles() {
                let gap = footprint.distance_to_point(&pose, o.position) - o.radius;
                episode.min_dynamic_clearance = episode.min_dynamic_clearance.min(gap);
            }
        }
        if episode.outcome == Outcome::Timeout
            && (goal[0] - pose.x).hypot(goal[1] - pose.y) <= config.episode.goal_tolerance
        {
            episode.outcome = Outcome::Reached;
        }
        episode.profile = profile;
        episode
    }
}

/// Index of the farthest waypoint of `path` at or after `from` that lies within `range` of the
/// robot and is in line of sight (the distance field along the segment stays at or above
/// `clearance`); `from` itself when none is.
fn local_goal(path: &[[f64; 2]], from: usize, pose: &Pose2, field: &Map2<f64>, range: f64, clearance: f64) -> usize {
    let here = [pose.x, pose.y];
    let step = field.resolution / 2.0;
    let threshold = clearance.min(field.at(here).unwrap_or(0.0) * 0.99);
    for j in (from + 1..path.len()).rev() {
        let q = path[j];
        if (q[0] - here[0]).hypot(q[1] - here[1]) > range {
            continue;
        }
        if segment_min_distance(field, here, q, step) >= threshold {
            return j;
        }
    }
    from.min(path.len() - 1)
}
