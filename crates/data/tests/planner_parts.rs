//! Planner components against the spec's vectors and brute force: distance fields, A*,
//! traversability, known map, truncated VO, integration.

use std::collections::HashMap;
use std::f64::consts::PI;

use data::Pose2;
use data::planner::{
    AStar, CappedDistance, Cell, Command, EdgeRules, KnownMap, Map2, ReceptiveField, Roadmap, dt1d, edt,
    in_truncated_vo, integrate, point_velocity, traversability,
};
use data::rng::Rng;
use proptest::prelude::*;

mod common;

fn vectors() -> serde_json::Value {
    let path = common::repo().join("tests/fixtures/reference-vectors.json");
    serde_json::from_str(&std::fs::read_to_string(path).expect("reference vectors")).unwrap()
}

fn matrix(v: &serde_json::Value) -> Vec<Vec<f64>> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|r| r.as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect())
        .collect()
}

#[test]
fn dt1d_matches_the_spec_vector() {
    let v = vectors();
    let f: Vec<f64> = v["edt"]["DT1D"]["f"].as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect();
    let want: Vec<f64> =
        v["edt"]["DT1D"]["d"].as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect();
    let mut d = vec![0.0; f.len()];
    dt1d(&f, &mut d, &mut vec![0; f.len()], &mut vec![0.0; f.len() + 1]);
    assert_eq!(d, want);
}

#[test]
fn edt_matches_the_scipy_vectors() {
    let v = vectors();
    for (name, sampling) in [("EDT1_scipy_doc_example", [1.0, 1.0]), ("EDT2_sampling_2_1", [2.0, 1.0])] {
        let input = matrix(&v["edt"][name]["input"]);
        let want = matrix(&v["edt"][name]["output"]);
        let mask: Vec<bool> = input.iter().flatten().map(|&x| x != 0.0).collect();
        let got = edt(&mask, 5, 5, sampling);
        for (g, w) in got.iter().zip(want.iter().flatten()) {
            assert!((g - w).abs() < 1e-4, "{name}: {got:?}");
        }
    }
}

/// Brute force: distance to the nearest `false` element.
fn brute_edt(mask: &[bool], rows: usize, cols: usize, sampling: [f64; 2]) -> Vec<f64> {
    (0..rows * cols)
        .map(|i| {
            if !mask[i] {
                return 0.0;
            }
            (0..rows * cols)
                .filter(|&j| !mask[j])
                .map(|j| {
                    let dr = (i / cols) as f64 - (j / cols) as f64;
                    let dc = (i % cols) as f64 - (j % cols) as f64;
                    (dr * sampling[0]).hypot(dc * sampling[1])
                })
                .fold(f64::INFINITY, f64::min)
        })
        .collect()
}

proptest! {
    #[test]
    fn edt_equals_brute_force(rows in 1usize..14, cols in 1usize..14, density in 0.0f64..1.0, seed in any::<u64>(),
                              sr in 0.05f64..3.0, sc in 0.05f64..3.0) {
        let mut rng = Rng::new(seed);
        let mask: Vec<bool> = (0..rows * cols).map(|_| rng.unit() < density).collect();
        let got = edt(&mask, rows, cols, [sr, sc]);
        let want = brute_edt(&mask, rows, cols, [sr, sc]);
        for (g, w) in got.iter().zip(&want) {
            prop_assert!((g - w).abs() < 1e-9 || (g.is_infinite() && w.is_infinite()), "{} vs {}", g, w);
        }
    }

    #[test]
    fn capped_distance_equals_capped_brute_force(seed in any::<u64>(), cap in 0.05f64..0.6, n in 0usize..30) {
        let mut rng = Rng::new(seed);
        let map = Map2::filled([0.0, 0.0], 0.05, 17, 13, false);
        let mut capped = CappedDistance::new(&map, cap);
        let mut occupied = map.clone();
        for _ in 0..n {
            let (ix, iy) = (rng.below(17) as usize, rng.below(13) as usize);
            occupied.set(ix, iy, true);
            capped.add_obstacle(ix, iy);
        }
        let free: Vec<bool> = occupied.cells.iter().map(|&o| !o).collect();
        let exact = edt(&free, 13, 17, [0.05, 0.05]);
        for (g, w) in capped.map().cells.iter().zip(&exact) {
            prop_assert!((g - w.min(cap)).abs() < 1e-9, "{} vs min({}, {})", g, w, cap);
        }
    }
}

#[test]
fn traversability_ors_the_slices_below_z_limit() {
    let slice = |cells: [bool; 4]| Map2 {
        origin: [0.0, 0.0],
        resolution: 0.05,
        width: 2,
        height: 2,
        cells: cells.to_vec(),
    };
    let mut slices = vec![slice([false; 4]); 16];
    slices[0] = slice([true, false, false, false]);
    slices[6] = slice([false, true, false, false]); // [0.6, 0.7): below the 0.7 m limit
    slices[7] = slice([false, false, true, false]); // [0.7, 0.8): a table top the robot fits under
    let map = traversability(&slices, 0.1, 0.7);
    assert_eq!(map.cells, vec![true, true, false, false]);
}

/// Dijkstra by brute force (repeated relaxation) on an edge list.
fn bellman_ford(n: usize, edges: &[(usize, usize, f64)], start: usize) -> Vec<f64> {
    let mut d = vec![f64::INFINITY; n];
    d[start] = 0.0;
    for _ in 0..n {
        for &(a, b, w) in edges {
            d[b] = d[b].min(d[a] + w);
            d[a] = d[a].min(d[b] + w);
        }
    }
    d
}

proptest! {
    #[test]
    fn astar_is_optimal_on_random_graphs(seed in any::<u64>(), n in 2usize..25, m in 0usize..80) {
        let mut rng = Rng::new(seed);
        let points: Vec<[f64; 2]> = (0..n).map(|_| [rng.range(0.0, 10.0), rng.range(0.0, 10.0)]).collect();
        let dist = |a: usize, b: usize| (points[a][0] - points[b][0]).hypot(points[a][1] - points[b][1]);
        let edges: Vec<(usize, usize, f64)> = (0..m)
            .map(|_| {
                let (a, b) = (rng.below(n as u64) as usize, rng.below(n as u64) as usize);
                (a, b, dist(a, b) * rng.range(1.0, 3.0)) // never below length: admissible
            })
            .collect();
        let mut adjacency: HashMap<usize, Vec<(usize, f64)>> = HashMap::new();
        for &(a, b, w) in &edges {
            adjacency.entry(a).or_default().push((b, w));
            adjacency.entry(b).or_default().push((a, w));
        }
        let (start, goal) = (0, n - 1);
        let want = bellman_ford(n, &edges, start)[goal];
        let got = AStar::default().search(
            n,
            start,
            goal,
            |u, visit| {
                for &(v, w) in adjacency.get(&u).map(Vec::as_slice).unwrap_or(&[]) {
                    visit(v, w);
                }
            },
            |u| dist(u, goal),
        );
        match got {
            None => prop_assert!(want.is_infinite()),
            Some(path) => {
                prop_assert!((path.cost - want).abs() < 1e-9, "{} vs {}", path.cost, want);
                prop_assert_eq!(path.nodes[0], start);
                prop_assert_eq!(*path.nodes.last().unwrap(), goal);
                // The path's own edges add up to its cost.
                let sum: f64 = path.nodes.windows(2).map(|w| {
                    edges.iter().filter(|e| (e.0 == w[0] && e.1 == w[1]) || (e.1 == w[0] && e.0 == w[1]))
                        .map(|e| e.2).fold(f64::INFINITY, f64::min)
                }).sum();
                prop_assert!((sum - path.cost).abs() < 1e-9);
            }
        }
    }
}

#[test]
fn astar_matches_the_spec_vector() {
    let v = &vectors()["astar"];
    let names: Vec<String> = v["nodes"].as_object().unwrap().keys().cloned().collect();
    let index = |name: &str| names.iter().position(|n| n == name).unwrap();
    let point = |name: &str| {
        let p = v["nodes"][name].as_array().unwrap();
        [p[0].as_f64().unwrap(), p[1].as_f64().unwrap()]
    };
    let mut adjacency = vec![Vec::new(); names.len()];
    let mut length_adjacency = vec![Vec::new(); names.len()];
    for (key, cost) in v["edge_costs"].as_object().unwrap() {
        let (a, b) = key.split_once('-').unwrap();
        let (pa, pb) = (point(a), point(b));
        let length = (pa[0] - pb[0]).hypot(pa[1] - pb[1]);
        for (x, y) in [(index(a), index(b)), (index(b), index(a))] {
            adjacency[x].push((y, cost.as_f64().unwrap()));
            length_adjacency[x].push((y, length));
        }
    }
    let goal = point("G");
    let h = |i: usize| {
        let p = point(&names[i]);
        (p[0] - goal[0]).hypot(p[1] - goal[1])
    };
    for (adj, path_key, cost_key) in [
        (&adjacency, "path_clearance", "cost_clearance"),
        (&length_adjacency, "path_pure_length", "cost_pure_length"),
    ] {
        let path = AStar::default()
            .search(
                names.len(),
                index("S"),
                index("G"),
                |u, visit| adj[u].iter().for_each(|&(m, w)| visit(m, w)),
                h,
            )
            .unwrap();
        let want: Vec<usize> =
            v[path_key].as_array().unwrap().iter().map(|n| index(n.as_str().unwrap())).collect();
        assert_eq!(path.nodes, want);
        assert!((path.cost - v[cost_key].as_f64().unwrap()).abs() < 1e-5);
    }
}

/// A 6 × 4 m room split by a wall at x = 3 m with two openings: a narrow one (0.6 m) on the
/// straight line from start to goal and a wide one (1.2 m) off it.
fn two_door_map() -> Map2<bool> {
    let r = 0.05;
    let mut map = Map2::filled([0.0, 0.0], r, 120, 80, false);
    for iy in 0..80 {
        for ix in 58..62 {
            let y = (iy as f64 + 0.5) * r;
            let narrow = (1.7..2.3).contains(&y); // 0.6 m opening at y = 2
            let wide = (2.7..3.9).contains(&y); // 1.2 m opening near the top
            if !narrow && !wide {
                map.set(ix, iy, true);
            }
        }
    }
    map
}

#[test]
fn the_papers_cost_prefers_the_high_clearance_route() {
    let map = two_door_map();
    let field = data::planner::clearance(&map);
    let roadmap = Roadmap::sample(&map, 0.2, 0.0, 0.45, 0.025, &mut Rng::new(1));
    let mut state = roadmap.state();
    roadmap.update_clearance(&mut state, &field, None);
    let (start, goal) = ([1.0, 2.0], [5.0, 2.0]);
    let mut plan = |penalty: f64| {
        let rules = EdgeRules { clearance: 0.2, penalty, preferred: 0.45, link_radius: 0.5 };
        roadmap.plan(&mut state, start, goal, &field, &rules, &[]).expect("a path")
    };
    // Where the path crosses the wall's plane x = 3 m.
    let through_narrow = |path: &[[f64; 2]]| {
        path.windows(2).any(|w| {
            let (a, b) = (w[0], w[1]);
            let crosses = (a[0] - 3.0) * (b[0] - 3.0) <= 0.0 && a[0] != b[0];
            crosses && a[1] + (3.0 - a[0]) / (b[0] - a[0]) * (b[1] - a[1]) < 2.5
        })
    };
    let (short, _) = plan(0.0);
    assert!(through_narrow(&short), "pure length takes the narrow door: {short:?}");
    let (safe, cost) = plan(10.0);
    assert!(!through_narrow(&safe), "λ = 10 takes the wide door: {safe:?}");
    let length: f64 = safe.windows(2).map(|w| (w[0][0] - w[1][0]).hypot(w[0][1] - w[1][1])).sum();
    assert!(cost >= length - 1e-9, "w(e) ≥ ‖p_i − p_j‖");
}

#[test]
fn known_map_sees_only_what_is_visible_in_the_field() {
    // A wall at x ∈ [3, 3.1) m and a second wall behind it at x ∈ [3.5, 3.6).
    let mut truth = Map2::filled([0.0, 0.0], 0.05, 200, 200, false);
    for iy in 0..200 {
        for ix in [100, 101, 110, 111] {
            truth.set(ix, iy, true);
        }
    }
    let field = ReceptiveField { x_min: -2.0, x_max: 4.0, y_min: -2.0, y_max: 2.0 };
    let mut known = KnownMap::new(&truth, 0.5);
    let robot = Pose2::new(3.0, 5.0, 0.0);
    let added = known.observe(&robot, &truth, &field, 720);
    let state = |x: f64, y: f64| known.cells().at([x, y]).unwrap();
    assert_eq!(state(4.0, 5.0), Cell::Free);
    assert_eq!(state(5.02, 5.0), Cell::Occupied, "the near wall is seen");
    assert_eq!(state(5.07, 5.0), Cell::Unknown, "the wall's back face is hidden");
    assert_eq!(state(5.52, 5.0), Cell::Unknown, "the far wall is hidden behind the near one");
    assert_eq!(state(3.0, 7.5), Cell::Unknown, "outside the field to the left (2 m)");
    assert_eq!(state(1.5, 5.0), Cell::Free, "1.5 m behind is inside the field");
    assert_eq!(state(0.5, 5.0), Cell::Unknown, "2.5 m behind is outside");
    assert!(added > 0);
    // Distances come from known obstacles only.
    let d = known.distance().at([4.52, 5.0]).unwrap();
    assert!((d - 0.5).abs() < 0.051, "{d}");
    assert!(known.take_changed().is_some());
    assert_eq!(known.observe(&robot, &truth, &field, 720), 0, "nothing new the second time");
}

#[test]
fn truncated_vo_matches_the_spec_example() {
    // p = (4, 0.2), w = (2, 0), R = 1: the disc is reached at t = 1.5101 s.
    assert!(in_truncated_vo([4.0, 0.2], [2.0, 0.0], 1.0, 5.0));
    assert!(in_truncated_vo([4.0, 0.2], [2.0, 0.0], 1.0, 1.52));
    assert!(!in_truncated_vo([4.0, 0.2], [2.0, 0.0], 1.0, 1.50), "truncated: too far to reach in time");
    assert!(!in_truncated_vo([4.0, 0.2], [-2.0, 0.0], 1.0, 5.0), "opening");
    assert!(!in_truncated_vo([4.0, 0.2], [0.0, 2.0], 1.0, 5.0), "outside the cone");
    assert!(in_truncated_vo([0.5, 0.0], [0.1, 0.0], 1.0, 0.1), "inside the disc and closing");
    assert!(!in_truncated_vo([0.5, 0.0], [-0.1, 0.0], 1.0, 0.1), "inside the disc but leaving");
}

proptest! {
    #[test]
    fn truncated_vo_equals_closest_approach(px in -5.0f64..5.0, py in -5.0f64..5.0, wx in -3.0f64..3.0,
                                           wy in -3.0f64..3.0, radius in 0.1f64..1.5, horizon in 0.1f64..4.0) {
        // Independent formulation: the point reaches the disc within the horizon iff the closest
        // approach of t·w to p over t ∈ [0, horizon] is inside the disc.
        let (a, b) = (wx * wx + wy * wy, px * wx + py * wy);
        prop_assume!(a > 1e-6);
        let t = (b / a).clamp(0.0, horizon);
        let closest = (px - t * wx).hypot(py - t * wy);
        let closing = b > 0.0;
        let margin = (closest - radius).abs();
        prop_assume!(margin > 1e-6);
        prop_assert_eq!(in_truncated_vo([px, py], [wx, wy], radius, horizon), closing && closest < radius);
    }

    #[test]
    fn integration_matches_fine_euler(vx in 0.0f64..1.0, vy in -0.5f64..0.5, omega in -2.0f64..2.0, t in 0.0f64..2.0,
                                      yaw in -PI..PI) {
        let start = Pose2::new(1.0, -2.0, yaw);
        let u = Command { vx, vy, omega };
        let exact = integrate(&start, &u, t);
        let n = 20_000;
        let mut p = start;
        for _ in 0..n {
            let v = point_velocity(p.yaw, &u, [0.0, 0.0]);
            let h = t / n as f64;
            p = Pose2::new(p.x + v[0] * h, p.y + v[1] * h, p.yaw + omega * h);
        }
        prop_assert!((p.x - exact.x).abs() < 1e-3 && (p.y - exact.y).abs() < 1e-3);
        prop_assert!(data::wrap_angle(p.yaw - exact.yaw).abs() < 1e-6);
    }
}
