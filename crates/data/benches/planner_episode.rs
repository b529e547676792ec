//! The A*+VO planner on a standard indoor world: a 12 × 9 m flat of four rooms joined by doors,
//! with furniture and two pedestrians. One iteration drives a tour of episodes (goal after goal,
//! re-planning every K steps) of at least 2,000 control steps on one thread; throughput is in
//! control steps. Goal (issue 3): a 2,000-step episode in under 50 ms.

use std::hint::black_box;
use std::time::Duration;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use data::Pose2;
use data::planner::{Knowledge, Map2, PlannerConfig, PlannerMap, Profile, Walker, Walkers};

const TOUR_STEPS: usize = 2_000;

/// Outer walls, a corridor-like cross of inner walls with four doors, and furniture.
fn flat() -> Map2<bool> {
    let mut map = Map2::filled([0.0, 0.0], 0.05, 240, 180, false);
    let mut fill = |x0: f64, y0: f64, x1: f64, y1: f64| {
        for iy in 0..map.height {
            for ix in 0..map.width {
                let [x, y] = map.center(ix, iy);
                if (x0..x1).contains(&x) && (y0..y1).contains(&y) {
                    map.set(ix, iy, true);
                }
            }
        }
    };
    for (x0, y0, x1, y1) in
        [(0.0, 0.0, 12.0, 0.1), (0.0, 8.9, 12.0, 9.0), (0.0, 0.0, 0.1, 9.0), (11.9, 0.0, 12.0, 9.0)]
    {
        fill(x0, y0, x1, y1);
    }
    // Inner walls at x = 6 and y = 4.5, each with a 1 m door per half.
    fill(6.0, 0.0, 6.1, 1.5);
    fill(6.0, 2.5, 6.1, 6.0);
    fill(6.0, 7.0, 6.1, 9.0);
    fill(0.0, 4.5, 2.0, 4.6);
    fill(3.0, 4.5, 8.5, 4.6);
    fill(9.5, 4.5, 12.0, 4.6);
    // Furniture: tables, a sofa, shelves, a bed, a pillar.
    for (x0, y0, x1, y1) in [
        (2.0, 1.5, 3.2, 2.3),
        (0.1, 3.6, 1.8, 4.5),
        (8.0, 1.0, 10.0, 1.8),
        (11.4, 2.0, 11.9, 4.0),
        (2.0, 6.5, 4.0, 8.2),
        (9.0, 6.0, 9.3, 6.3),
        (7.0, 8.4, 11.0, 8.9),
    ] {
        fill(x0, y0, x1, y1);
    }
    map
}

fn walkers() -> Walkers {
    let walker = |path: Vec<[f64; 2]>, speed: f64| Walker::new(path, speed, 0.25, 0.4, 3.0);
    Walkers::new(vec![walker(vec![[7.0, 3.0], [11.0, 3.0]], 0.6), walker(vec![[1.0, 6.0], [5.0, 6.0]], 0.5)])
}

/// Drives goal after goal around the flat until at least `TOUR_STEPS` control steps; returns
/// the steps driven, goals reached and the summed phase times.
fn tour(planner: &PlannerMap) -> (usize, usize, Profile) {
    let goals = [[9.0, 3.0], [9.5, 7.0], [1.5, 7.5], [1.0, 1.0], [5.0, 3.0], [4.5, 7.5]];
    let mut crowd = walkers();
    let mut pose = Pose2::new(4.5, 1.0, 0.0);
    let (mut steps, mut reached, mut profile) = (0, 0, Profile::default());
    for goal in goals.iter().cycle() {
        if steps >= TOUR_STEPS {
            break;
        }
        let episode = planner.plan_episode(pose, *goal, &mut crowd, Knowledge::Observed);
        steps += episode.decisions.len().max(1);
        reached += usize::from(episode.outcome == data::planner::Outcome::Reached);
        pose = *episode.poses.last().expect("an episode has its start pose");
        let p = episode.profile;
        profile.distance_field += p.distance_field;
        profile.roadmap += p.roadmap;
        profile.astar += p.astar;
        profile.vo += p.vo;
        profile.local_goal += p.local_goal;
    }
    (steps, reached, profile)
}

fn planner_episode(c: &mut Criterion) {
    let planner = PlannerMap::new(flat(), PlannerConfig::default(), 7);
    let (steps, reached, p) = tour(&planner);
    let total = (p.distance_field + p.roadmap + p.astar + p.vo).as_secs_f64();
    let share =
        |d: Duration| format!("{:.1} ms ({:.0} %)", d.as_secs_f64() * 1e3, 100.0 * d.as_secs_f64() / total);
    println!(
        "tour: {steps} steps, {reached} goals reached; setup: distance field {:.2} ms, roadmap sampling {:.2} ms \
         ({} nodes, {} edges); per tour: distance field {}, roadmap {}, A* {}, VO {} (local goals {})",
        planner.setup.0.as_secs_f64() * 1e3,
        planner.setup.1.as_secs_f64() * 1e3,
        planner.roadmap.nodes.len(),
        planner.roadmap.edges.len(),
        share(p.distance_field),
        share(p.roadmap),
        share(p.astar),
        share(p.vo),
        share(p.local_goal),
    );
    let mut group = c.benchmark_group("planner");
    group.sample_size(10);
    group.throughput(Throughput::Elements(steps as u64));
    group.bench_function("indoor_tour_control_steps", |b| b.iter(|| black_box(tour(&planner))));
    group.bench_function("scene_setup_edt_and_roadmap", |b| {
        b.iter(|| black_box(PlannerMap::new(flat(), PlannerConfig::default(), 7)))
    });
    group.finish();
}

criterion_group!(benches, planner_episode);
criterion_main!(benches);
