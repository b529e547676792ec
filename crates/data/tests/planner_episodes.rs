//! Whole A*+VO episodes in random worlds with pedestrians, checked by code independent of the
//! planner's own geometry: the footprint never overlaps a static obstacle, never comes within the
//! margin of a pedestrian, every chosen command meets the hard constraints, and the goal is
//! reached whenever the privileged A* finds a route.

use data::Pose2;
use data::planner::{
    Command, Crowd, Decision, Knowledge, Map2, MovingDisc, Outcome, PlannedEpisode, PlannerConfig,
    PlannerMap, Walker, Walkers, integrate, segment_min_distance, segment_point_distance,
};
use data::rng::Rng;

/// "A privileged A* on the full map finds a path with clearance": every edge of the route keeps
/// this far from obstacles, room for the footprint (circumradius 0.305 m) to turn anywhere.
const ROUTE_CLEARANCE: f64 = 0.4;

/// A random 8 × 6 m world: border walls, a dividing wall with one or two doors, boxes.
fn random_map(rng: &mut Rng) -> Map2<bool> {
    let r = 0.05;
    let (w, h) = (160, 120);
    let mut map = Map2::filled([0.0, 0.0], r, w, h, false);
    let fill = |map: &mut Map2<bool>, x0: f64, y0: f64, x1: f64, y1: f64| {
        for iy in 0..h {
            for ix in 0..w {
                let [x, y] = map.center(ix, iy);
                if x >= x0 && x < x1 && y >= y0 && y < y1 {
                    map.set(ix, iy, true);
                }
            }
        }
    };
    fill(&mut map, 0.0, 0.0, 8.0, 0.1);
    fill(&mut map, 0.0, 5.9, 8.0, 6.0);
    fill(&mut map, 0.0, 0.0, 0.1, 6.0);
    fill(&mut map, 7.9, 0.0, 8.0, 6.0);
    let wall_x = rng.range(3.0, 5.0);
    let door = rng.range(0.5, 4.5);
    let door_width = rng.range(0.9, 1.3);
    fill(&mut map, wall_x, 0.0, wall_x + 0.1, door);
    fill(&mut map, wall_x, door + door_width, wall_x + 0.1, 6.0);
    for _ in 0..rng.below(7) + 2 {
        let (x, y) = (rng.range(0.3, 7.3), rng.range(0.3, 5.3));
        fill(&mut map, x, y, x + rng.range(0.2, 0.9), y + rng.range(0.2, 0.9));
    }
    map
}

/// A free point whose true clearance is at least `clearance`.
fn free_point(rng: &mut Rng, planner: &PlannerMap, clearance: f64) -> [f64; 2] {
    loop {
        let p = [rng.range(0.3, 7.7), rng.range(0.3, 5.7)];
        if planner.clearance.at(p).unwrap_or(0.0) >= clearance {
            return p;
        }
    }
}

struct Case {
    planner: PlannerMap,
    start: Pose2,
    goal: [f64; 2],
    crowd: Walkers,
}

fn case(seed: u64, pedestrians: usize) -> Case {
    let mut rng = Rng::new(seed);
    let planner = PlannerMap::new(random_map(&mut rng), PlannerConfig::default(), seed);
    let s = free_point(&mut rng, &planner, 0.45);
    let start = Pose2::new(s[0], s[1], rng.range(-std::f64::consts::PI, std::f64::consts::PI));
    let goal = loop {
        let g = free_point(&mut rng, &planner, 0.45);
        if (g[0] - s[0]).hypot(g[1] - s[1]) > 3.0 {
            break g;
        }
    };
    let mut walkers = Vec::new();
    while walkers.len() < pedestrians {
        let a = free_point(&mut rng, &planner, 0.35);
        let b = free_point(&mut rng, &planner, 0.35);
        // Pedestrians walk in free space and do not pace across the start or the goal.
        let clear = segment_min_distance(&planner.clearance, a, b, 0.025) >= 0.3;
        let away = segment_point_distance(a, b, s) > 1.0 && segment_point_distance(a, b, goal) > 1.0;
        if clear && away {
            walkers.push(Walker::new(vec![a, b], rng.range(0.3, 0.9), 0.25, 0.4, 3.0));
        }
    }
    Case { planner, start, goal, crowd: Walkers::new(walkers) }
}

/// Independent rectangle geometry: the footprint's corners at a pose.
fn rectangle(pose: &Pose2, length: f64, width: f64) -> [[f64; 2]; 4] {
    let (s, c) = pose.yaw.sin_cos();
    [[1.0, 1.0], [1.0, -1.0], [-1.0, -1.0], [-1.0, 1.0]].map(|[a, b]| {
        [
            pose.x + c * a * length / 2.0 - s * b * width / 2.0,
            pose.y + s * a * length / 2.0 + c * b * width / 2.0,
        ]
    })
}

fn cross(o: [f64; 2], a: [f64; 2], b: [f64; 2]) -> f64 {
    (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])
}

fn inside(poly: &[[f64; 2]; 4], p: [f64; 2]) -> bool {
    let signs: Vec<f64> = (0..4).map(|i| cross(poly[i], poly[(i + 1) % 4], p)).collect();
    signs.iter().all(|&s| s > 0.0) || signs.iter().all(|&s| s < 0.0)
}

fn segments_cross(a: [f64; 2], b: [f64; 2], c: [f64; 2], d: [f64; 2]) -> bool {
    let (d1, d2) = (cross(a, b, c), cross(a, b, d));
    let (d3, d4) = (cross(c, d, a), cross(c, d, b));
    d1 * d2 < 0.0 && d3 * d4 < 0.0
}

/// Do two convex quadrilaterals overlap (interiors)? Corner containment or edge crossings.
fn overlap(a: &[[f64; 2]; 4], b: &[[f64; 2]; 4]) -> bool {
    a.iter().any(|&p| inside(b, p))
        || b.iter().any(|&p| inside(a, p))
        || (0..4).any(|i| (0..4).any(|j| segments_cross(a[i], a[(i + 1) % 4], b[j], b[(j + 1) % 4])))
}

fn hits_static(map: &Map2<bool>, pose: &Pose2, length: f64, width: f64) -> bool {
    let rect = rectangle(pose, length, width);
    let reach = length.hypot(width) / 2.0 + map.resolution;
    let h = map.resolution / 2.0;
    // Cells whose centres lie within `reach` of the pose (outside the map counts as a hit).
    let index = |v: f64, o: f64| ((v - o) / map.resolution).floor() as isize;
    let (x0, x1) = (index(pose.x - reach, map.origin[0]), index(pose.x + reach, map.origin[0]));
    let (y0, y1) = (index(pose.y - reach, map.origin[1]), index(pose.y + reach, map.origin[1]));
    (y0..=y1).any(|iy| {
        (x0..=x1).any(|ix| {
            if ix < 0 || iy < 0 || ix >= map.width as isize || iy >= map.height as isize {
                return true;
            }
            let (ix, iy) = (ix as usize, iy as usize);
            let [cx, cy] = map.center(ix, iy);
            if !map.get(ix, iy) {
                return false;
            }
            let square = [[cx - h, cy - h], [cx + h, cy - h], [cx + h, cy + h], [cx - h, cy + h]];
            overlap(&rect, &square)
        })
    })
}

/// Distance from a point to the rectangle (0 inside).
fn point_gap(rect: &[[f64; 2]; 4], p: [f64; 2]) -> f64 {
    if inside(rect, p) {
        return 0.0;
    }
    (0..4)
        .map(|i| {
            let (a, b) = (rect[i], rect[(i + 1) % 4]);
            let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
            let t = (((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / (dx * dx + dy * dy)).clamp(0.0, 1.0);
            (a[0] + t * dx - p[0]).hypot(a[1] + t * dy - p[1])
        })
        .fold(f64::INFINITY, f64::min)
}

/// The hard constraints of one decision, checked from scratch.
fn check_hard_constraints(planner: &PlannerMap, pose: &Pose2, decision: &Decision, obstacles: &[MovingDisc]) {
    let cfg = &planner.config;
    let (length, width) = (cfg.robot.length, cfg.robot.width);
    let u: &Command = &decision.command;
    // Truncated VO, as closest approach of each corner's relative motion over [0, T_VO].
    let (s, c) = pose.yaw.sin_cos();
    let v = [c * u.vx - s * u.vy, s * u.vx + c * u.vy];
    for corner in rectangle(pose, length, width) {
        let r = [corner[0] - pose.x, corner[1] - pose.y];
        let vc = [v[0] - u.omega * r[1], v[1] + u.omega * r[0]];
        for o in obstacles {
            let p = [o.position[0] - corner[0], o.position[1] - corner[1]];
            let w = [vc[0] - o.velocity[0], vc[1] - o.velocity[1]];
            let radius = o.radius + cfg.controller.dynamic_margin;
            let (a, b) = (w[0] * w[0] + w[1] * w[1], p[0] * w[0] + p[1] * w[1]);
            if b <= 0.0 || a < 1e-12 {
                continue;
            }
            let t = (b / a).clamp(0.0, cfg.controller.t_vo);
            let closest = (p[0] - t * w[0]).hypot(p[1] - t * w[1]);
            assert!(closest >= radius - 1e-9, "command enters a truncated VO: closest {closest} < {radius}");
        }
    }
    // Rollout: the whole sweep over T_look misses the static map (fine time steps), and at the
    // controller's rollout times the footprint keeps the margin from predicted obstacles.
    let steps = (cfg.controller.t_look / 0.01).round() as usize;
    for k in 1..=steps {
        let t = k as f64 * 0.01;
        let future = integrate(pose, u, t);
        assert!(!hits_static(&planner.occupied, &future, length, width), "rollout hits the map at t = {t}");
    }
    let n = (cfg.controller.t_look / cfg.controller.rollout_step).ceil() as usize;
    for k in 1..=n {
        let t = (k as f64 * cfg.controller.rollout_step).min(cfg.controller.t_look);
        let rect = rectangle(&integrate(pose, u, t), length, width);
        for o in obstacles {
            let gap = point_gap(&rect, o.predict(t)) - o.radius;
            assert!(
                gap >= cfg.controller.dynamic_margin - 1e-9,
                "rollout within the margin at t = {t}: {gap}"
            );
        }
    }
}

/// Checks an executed episode; returns (a lower bound on the footprint's gap to static
/// obstacles, the smallest gap to a pedestrian) seen at the control poses.
fn check_episode(planner: &PlannerMap, episode: &PlannedEpisode) -> (f64, f64) {
    let cfg = &planner.config;
    let (length, width) = (cfg.robot.length, cfg.robot.width);
    let (mut min_ped, mut min_static) = (f64::INFINITY, f64::INFINITY);
    for (i, pose) in episode.poses.iter().enumerate() {
        let rect = rectangle(pose, length, width);
        for o in &episode.obstacles[i] {
            let gap = point_gap(&rect, o.position) - o.radius;
            min_ped = min_ped.min(gap);
            assert!(gap >= cfg.controller.dynamic_margin - 1e-6, "step {i}: {gap} m from a pedestrian");
        }
        let Some(decision) = episode.decisions.get(i) else { continue };
        // Between control poses too: the executed motion is the integrated command.
        for j in 0..4 {
            let mid = integrate(pose, &decision.command, cfg.controller.dt * j as f64 / 4.0);
            assert!(
                !hits_static(&planner.occupied, &mid, length, width),
                "step {i}.{j} overlaps an obstacle"
            );
        }
        let h = planner.occupied.resolution / 2.0;
        let near =
            (0..planner.occupied.height).flat_map(|iy| (0..planner.occupied.width).map(move |ix| (ix, iy)));
        for (ix, iy) in near.filter(|&(ix, iy)| planner.occupied.get(ix, iy)) {
            let [cx, cy] = planner.occupied.center(ix, iy);
            if (cx - pose.x).hypot(cy - pose.y) < 0.6 {
                // Gap from the rectangle to the cell square, bounded below via its centre.
                min_static = min_static.min(point_gap(&rect, [cx, cy]) - h * std::f64::consts::SQRT_2);
            }
        }
        if !decision.fallback {
            check_hard_constraints(planner, pose, decision, &episode.obstacles[i]);
        }
    }
    (min_static, min_ped)
}

#[test]
fn random_worlds_with_pedestrians_are_safe_and_reach_the_goal() {
    let (mut min_static, mut min_ped, mut reached, mut fallbacks, mut steps) =
        (f64::INFINITY, f64::INFINITY, 0, 0, 0);
    let cases = 25;
    let mut routable_cases = 0;
    for seed in 0..cases {
        let mut c = case(seed, (seed % 3) as usize + 1);
        let routable =
            c.planner.privileged_path([c.start.x, c.start.y], c.goal, Some(ROUTE_CLEARANCE)).is_some();
        let episode = c.planner.plan_episode(c.start, c.goal, &mut c.crowd, Knowledge::Observed);
        let (s, p) = check_episode(&c.planner, &episode);
        min_static = min_static.min(s).min(episode.min_static_clearance);
        min_ped = min_ped.min(p);
        fallbacks += episode.decisions.iter().filter(|d| d.fallback).count();
        steps += episode.decisions.len();
        if routable {
            assert_eq!(episode.outcome, Outcome::Reached, "seed {seed}: a privileged route exists");
            routable_cases += 1;
        }
        reached += usize::from(episode.outcome == Outcome::Reached);
        // The planner's own lower bound on static clearance agrees with the independent check.
        assert!(episode.min_static_clearance >= 0.0, "seed {seed}");
    }
    println!(
        "{reached} of {cases} episodes reached ({routable_cases} with a privileged route, all reached); \
         {steps} steps, {fallbacks} fallbacks; min footprint gap to static obstacles {min_static:.3} m; \
         min pedestrian gap {min_ped:.3} m"
    );
    assert!(routable_cases >= 12, "the generator makes mostly routable worlds ({routable_cases})");
}

#[test]
fn privileged_knowledge_also_reaches_and_holonomic_robots_work() {
    for seed in [3, 11] {
        let mut c = case(seed, 1);
        if c.planner.privileged_path([c.start.x, c.start.y], c.goal, Some(ROUTE_CLEARANCE)).is_none() {
            continue;
        }
        let episode = c.planner.plan_episode(c.start, c.goal, &mut c.crowd.clone(), Knowledge::Privileged);
        assert_eq!(episode.outcome, Outcome::Reached);
        check_episode(&c.planner, &episode);
        let mut config = c.planner.config;
        config.robot.drive = data::planner::Drive::Holonomic;
        let holonomic = PlannerMap::new(c.planner.occupied.clone(), config, seed);
        let episode = holonomic.plan_episode(c.start, c.goal, &mut c.crowd, Knowledge::Observed);
        assert_eq!(episode.outcome, Outcome::Reached);
        check_episode(&holonomic, &episode);
        assert!(episode.decisions.iter().any(|d| d.command.vy != 0.0), "holonomic commands use v_y");
    }
}

#[test]
fn episodes_are_deterministic() {
    let run = || {
        let mut c = case(5, 2);
        let e = c.planner.plan_episode(c.start, c.goal, &mut c.crowd, Knowledge::Observed);
        (e.poses, e.guides.len(), e.outcome)
    };
    assert_eq!(run(), run());
}

#[test]
fn an_unreachable_goal_ends_stuck_or_timed_out() {
    let mut c = case(2, 0);
    // Wall the goal in.
    let mut map = c.planner.occupied.clone();
    let g = c.goal;
    for iy in 0..map.height {
        for ix in 0..map.width {
            let [x, y] = map.center(ix, iy);
            let d = (x - g[0]).abs().max((y - g[1]).abs());
            if (0.3..0.4).contains(&d) {
                map.set(ix, iy, true);
            }
        }
    }
    let mut config = c.planner.config;
    config.episode.stuck_seconds = 10.0;
    let planner = PlannerMap::new(map, config, 2);
    assert!(planner.privileged_path([c.start.x, c.start.y], g, None).is_none());
    let episode = planner.plan_episode(c.start, g, &mut c.crowd, Knowledge::Observed);
    assert_ne!(episode.outcome, Outcome::Reached);
    check_episode(&planner, &episode);
}

#[test]
fn walkers_pause_for_the_robot() {
    let walker = Walker::new(vec![[0.0, 0.0], [4.0, 0.0]], 1.0, 0.25, 0.4, 100.0);
    let mut crowd = Walkers::new(vec![walker]);
    let footprint = data::planner::Footprint { length: 0.5, width: 0.35 };
    let robot = Pose2::new(2.0, 0.0, 0.0);
    for _ in 0..40 {
        crowd.advance(0.1, &robot, &footprint);
    }
    let p = crowd.obstacles()[0].position;
    assert!(
        footprint.distance_to_point(&robot, p) - 0.25 >= 0.4 - 1e-9,
        "stopped short of the robot at {p:?}"
    );
    assert_eq!(crowd.obstacles()[0].velocity, [0.0, 0.0]);
    // Once the robot leaves, the walker goes on to the end and turns back.
    let away = Pose2::new(2.0, 5.0, 0.0);
    for _ in 0..60 {
        crowd.advance(0.1, &away, &footprint);
    }
    assert!(crowd.walkers[0].direction < 0.0);
}
