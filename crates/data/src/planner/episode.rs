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
use super::roadmap::{EdgeRules, Roadmap, clear_segment, link_cost, segment_point_distance};
use super::vo::{Controller, Decision, Situation, integrate};
use crate::pose::{Placement, Pose2, wrap_angle};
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
    /// The local-goal part of `vo`.
    pub local_goal: Duration,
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
    /// The VO local goal at each step (`local_goals[i]` steered `decisions[i]`).
    pub local_goals: Vec<[f64; 2]>,
    /// Every A* path used.
    pub guides: Vec<GuidePath>,
    pub outcome: Outcome,
    /// How often the robot was wedged and backed away from obstacles (see `choose`).
    pub recoveries: usize,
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
        let roadmap = Roadmap::sample(&occupied, m.node_spacing, m.jitter, m.connect_radius, step, &mut rng);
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

    /// A* on the full true map with edges needing `clearance` metres (the configured edge
    /// clearance when `None`): the privileged route and its cost, or `None` when the goal is
    /// unreachable.
    pub fn privileged_path(
        &self,
        start: [f64; 2],
        goal: [f64; 2],
        clearance: Option<f64>,
    ) -> Option<(Vec<[f64; 2]>, f64)> {
        let mut state = self.roadmap.state();
        self.roadmap.update_clearance(&mut state, &self.clearance, None);
        let mut rules = self.edge_rules();
        rules.clearance = clearance.unwrap_or(rules.clearance);
        self.roadmap.plan(&mut state, start, goal, &self.clearance, &rules, &[])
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
        let at = Placement::new(pose);
        if footprint.clear_by_distance(&at, &self.clearance, limit) {
            return limit;
        }
        let half_diagonal = self.occupied.resolution * std::f64::consts::FRAC_1_SQRT_2;
        footprint
            .bounding_cells(&at, &self.occupied, limit + half_diagonal)
            .filter(|&(ix, iy)| self.occupied.get(ix, iy))
            .map(|(ix, iy)| footprint.distance_to_point_at(&at, self.occupied.center(ix, iy)) - half_diagonal)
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
        let roadmap = &self.roadmap;
        let mut state = roadmap.state();
        let mut profile = Profile::default();
        let timed = |slot: &mut Duration, t: Instant| *slot += t.elapsed();
        {
            let t = Instant::now();
            match knowledge {
                Knowledge::Observed => roadmap.update_clearance(&mut state, known.distance(), None),
                Knowledge::Privileged => roadmap.update_clearance(&mut state, &self.clearance, None),
            }
            timed(&mut profile.roadmap, t);
        }
        let mut pose = start;
        let mut velocity = super::vo::Command::default();
        let mut episode = PlannedEpisode {
            poses: vec![start],
            decisions: Vec::new(),
            obstacles: vec![crowd.obstacles().to_vec()],
            local_goals: Vec::new(),
            guides: Vec::new(),
            outcome: Outcome::Timeout,
            recoveries: 0,
            min_static_clearance: f64::INFINITY,
            min_dynamic_clearance: f64::INFINITY,
            profile: Profile::default(),
        };
        let f = &config.following;
        let mut guide = Guide::new(vec![[start.x, start.y], goal], f.guide_spacing);
        let mut following = false;
        let mut recover_until = 0;
        let mut observed_from = None;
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
                // An observation from (almost) the pose of the last one adds nothing.
                let moved = observed_from.is_none_or(|o: Pose2| {
                    o.distance(&pose) > f.same_view || wrap_angle(o.yaw - pose.yaw).abs() > f.same_view
                });
                if knowledge == Knowledge::Observed && moved {
                    observed_from = Some(pose);
                    let t = Instant::now();
                    known.observe(&pose, &self.occupied, &config.known_map.field, config.known_map.rays);
                    let changed = known.take_changed();
                    timed(&mut profile.distance_field, t);
                    let t = Instant::now();
                    if let Some([ix0, iy0, ix1, iy1]) = changed {
                        let [x0, y0] = self.occupied.center(ix0, iy0);
                        let [x1, y1] = self.occupied.center(ix1, iy1);
                        roadmap.update_clearance(&mut state, known.distance(), Some([x0, y0, x1, y1]));
                    }
                    timed(&mut profile.roadmap, t);
                }
                let field = match knowledge {
                    Knowledge::Observed => known.distance(),
                    Knowledge::Privileged => &self.clearance,
                };
                // Pedestrians standing still in view block the roadmap, so the guide goes around
                // one that has stopped in the robot's way.
                let blocked: Vec<([f64; 2], f64)> = crowd
                    .obstacles()
                    .iter()
                    .filter(|o| o.velocity[0].hypot(o.velocity[1]) < f.standing_speed)
                    .filter(|o| footprint.distance_to_point(&pose, o.position) < c.local_goal_range)
                    .map(|o| (o.position, o.radius + c.dynamic_margin + rules.clearance))
                    .collect();
                let t = Instant::now();
                let here = [pose.x, pose.y];
                if let Some((waypoints, cost)) = roadmap.plan(&mut state, here, goal, field, &rules, &blocked)
                {
                    // Keep the route being followed unless it became unusable or the new one is
                    // clearly cheaper: near-equal routes would otherwise alternate.
                    let current = following
                        .then(|| {
                            guide.remaining_cost(
                                local_index,
                                here,
                                field,
                                &rules,
                                &blocked,
                                roadmap.sample_step,
                            )
                        })
                        .flatten();
                    if current.is_none_or(|old| cost < old - f.route_hysteresis) {
                        guide = Guide::new(waypoints.clone(), f.guide_spacing);
                        episode.guides.push(GuidePath { step, waypoints, cost });
                        local_index = 0;
                        following = true;
                    }
                }
                timed(&mut profile.astar, t);
            }
            let field = match knowledge {
                Knowledge::Observed => known.distance(),
                Knowledge::Privileged => &self.clearance,
            };
            let t = Instant::now();
            let t_goal = Instant::now();
            local_index = local_goal(
                &guide.dense,
                local_index,
                &pose,
                field,
                c.local_goal_range,
                c.line_of_sight_clearance,
            );
            profile.local_goal += t_goal.elapsed();
            let desired = controller.desired(&pose, &velocity, guide.dense[local_index], goal);
            let situation = Situation {
                pose,
                velocity,
                occupied: &self.occupied,
                clearance: &self.clearance,
                obstacles: crowd.obstacles(),
                desired,
            };
            // Wedged: hardly moved or turned over the last `wedged_steps` steps.
            if step >= f.wedged_steps && recover_until <= step {
                let then = episode.poses[step - f.wedged_steps];
                let turned = wrap_angle(pose.yaw - then.yaw).abs();
                if then.distance(&pose) < f.wedged_distance && turned < f.wedged_turn {
                    recover_until = step + f.recovery_steps;
                    episode.recoveries += 1;
                }
            }
            let decision = controller.choose(&situation, step < recover_until);
            timed(&mut profile.vo, t);
            pose = integrate(&pose, &decision.command, c.dt);
            velocity = decision.command;
            crowd.advance(c.dt, &pose, &footprint);
            episode.decisions.push(decision);
            episode.local_goals.push(guide.dense[local_index]);
            episode.poses.push(pose);
            episode.obstacles.push(crowd.obstacles().to_vec());
            episode.min_static_clearance = episode.min_static_clearance.min(self.static_gap(
                &footprint,
                &pose,
                config.preferred_clearance,
            ));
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

/// The A* path being followed: its waypoints, and the same path with points every
/// `spacing` metres, searched for local goals.
struct Guide {
    waypoints: Vec<[f64; 2]>,
    dense: Vec<[f64; 2]>,
    /// `dense[i]` lies on the segment `waypoints[segment[i] - 1] → waypoints[segment[i]]`.
    segment: Vec<usize>,
}

impl Guide {
    fn new(waypoints: Vec<[f64; 2]>, spacing: f64) -> Self {
        let (mut dense, mut segment) = (vec![waypoints[0]], vec![0]);
        for (s, w) in waypoints.windows(2).enumerate() {
            let n = ((w[1][0] - w[0][0]).hypot(w[1][1] - w[0][1]) / spacing).ceil().max(1.0) as usize;
            for k in 1..=n {
                let f = k as f64 / n as f64;
                dense.push([w[0][0] + f * (w[1][0] - w[0][0]), w[0][1] + f * (w[1][1] - w[0][1])]);
                segment.push(s + 1);
            }
        }
        Self { waypoints, dense, segment }
    }

    /// Cost of going from `robot` to the waypoint ahead of dense point `from` and on along the
    /// rest of the path, under the same rules as A*; `None` if a part is no longer usable.
    fn remaining_cost(
        &self,
        from: usize,
        robot: [f64; 2],
        field: &Map2<f64>,
        rules: &EdgeRules,
        blocked: &[([f64; 2], f64)],
        step: f64,
    ) -> Option<f64> {
        let ahead = self.segment[from].max(1);
        let mut points = vec![robot];
        points.extend_from_slice(&self.waypoints[ahead..]);
        let d_robot = field.at(robot).unwrap_or(0.0);
        let last = points.len() - 2;
        let mut cost = 0.0;
        for (k, w) in points.windows(2).enumerate() {
            if blocked.iter().any(|&(c, r)| segment_point_distance(w[0], w[1], c) < r) {
                return None;
            }
            let d_end = (k == last).then(|| field.at(w[1]).unwrap_or(0.0));
            cost += link_cost(field, w[0], w[1], (k == 0).then_some(d_robot), d_end, rules, step)?;
        }
        Some(cost)
    }
}

/// Index of the farthest waypoint of `path` after `from` that lies within `range` of the robot
/// and is in line of sight (the distance field along the segment stays at or above
/// `clearance`). When none is, the waypoint after the one nearest the robot: the local goal
/// never runs ahead of a robot that is not moving.
fn local_goal(
    path: &[[f64; 2]],
    from: usize,
    pose: &Pose2,
    field: &Map2<f64>,
    range: f64,
    clearance: f64,
) -> usize {
    let here = [pose.x, pose.y];
    let d_here = field.at(here).unwrap_or(0.0);
    for j in (from + 1..path.len()).rev() {
        let q = path[j];
        if (q[0] - here[0]).hypot(q[1] - here[1]) > range {
            continue;
        }
        if clear_segment(field, here, q, clearance, Some(d_here), None, field.resolution).is_some() {
            return j;
        }
    }
    let nearest = (0..path.len())
        .min_by(|&a, &b| {
            let d = |i: usize| (path[i][0] - here[0]).hypot(path[i][1] - here[1]);
            d(a).total_cmp(&d(b))
        })
        .unwrap_or(from);
    (nearest + 1).min(path.len() - 1)
}
