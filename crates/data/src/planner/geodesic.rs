//! Geodesic distance on the map: the length of the shortest path a disc of radius `r` can take
//! between two points, what SPL's shortest-path length `l` and the closed-loop evaluation's
//! `geodesic_start_distance` mean.
//!
//! Dijkstra over the 8-connected free cells (clearance ≥ `r`) finds the route; the cell path is
//! then pulled taut (each vertex joined to the farthest later one in line of sight), which
//! removes the grid's zig-zag: in open space the result is the straight line.

use std::cmp::Ordering;
use std::collections::BinaryHeap;

use super::map2::Map2;
use super::roadmap::segment_min_distance;

#[derive(PartialEq)]
struct Open(f64, usize);

impl Eq for Open {}

impl Ord for Open {
    fn cmp(&self, other: &Self) -> Ordering {
        other.0.total_cmp(&self.0)
    }
}

impl PartialOrd for Open {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}

/// The geodesic distance from `start` to `goal` (metres) for a disc of `radius` metres, given
/// `clearance` (metres to the nearest obstacle per cell, as [`super::clearance`] gives), or
/// `None` when either point lies outside the map or in a cell with less clearance, or no
/// route connects them.
pub fn geodesic_distance(clearance: &Map2<f64>, radius: f64, start: [f64; 2], goal: [f64; 2]) -> Option<f64> {
    let route = geodesic_route(clearance, radius, start, goal)?;
    Some(route.windows(2).map(|w| (w[1][0] - w[0][0]).hypot(w[1][1] - w[0][1])).sum())
}

/// The geodesic route itself: its vertices from `start` to `goal`, pulled taut (metres; `None`
/// as for [`geodesic_distance`]).
pub fn geodesic_route(
    clearance: &Map2<f64>,
    radius: f64,
    start: [f64; 2],
    goal: [f64; 2],
) -> Option<Vec<[f64; 2]>> {
    let free = |ix: usize, iy: usize| clearance.get(ix, iy) >= radius;
    let (sx, sy) = clearance.cell_of(start).filter(|&(x, y)| free(x, y))?;
    let (gx, gy) = clearance.cell_of(goal).filter(|&(x, y)| free(x, y))?;
    let (w, h) = (clearance.width, clearance.height);
    let index = |ix: usize, iy: usize| iy * w + ix;
    let mut cost = vec![f64::INFINITY; w * h];
    let mut parent = vec![usize::MAX; w * h];
    let mut open = BinaryHeap::new();
    cost[index(sx, sy)] = 0.0;
    open.push(Open(0.0, index(sx, sy)));
    let target = index(gx, gy);
    while let Some(Open(c, i)) = open.pop() {
        if i == target {
            break;
        }
        if c > cost[i] {
            continue;
        }
        let (ix, iy) = (i % w, i / w);
        for (dx, dy) in [(-1, -1), (0, -1), (1, -1), (-1, 0), (1, 0), (-1, 1), (0, 1), (1, 1)] {
            let (nx, ny) = (ix as isize + dx, iy as isize + dy);
            if nx < 0 || ny < 0 || nx >= w as isize || ny >= h as isize {
                continue;
            }
            let (nx, ny) = (nx as usize, ny as usize);
            // A diagonal move must not cut the corner of a blocked cell.
            if !free(nx, ny) || !free(nx, iy) || !free(ix, ny) {
                continue;
            }
            let step = if dx != 0 && dy != 0 { std::f64::consts::SQRT_2 } else { 1.0 };
            let next = c + step * clearance.resolution;
            let j = index(nx, ny);
            if next < cost[j] {
                cost[j] = next;
                parent[j] = i;
                open.push(Open(next, j));
            }
        }
    }
    if cost[target].is_infinite() {
        return None;
    }
    let mut cells = vec![target];
    while let Some(&last) = cells.last().filter(|&&c| parent[c] != usize::MAX) {
        cells.push(parent[last]);
    }
    let mut route: Vec<[f64; 2]> = vec![goal];
    route.extend(cells.iter().skip(1).rev().skip(1).rev().map(|&c| clearance.center(c % w, c / w)));
    route.push(start);
    route.reverse();
    Some(taut(clearance, radius, &route))
}

/// `route` pulled taut: from each kept vertex, straight to the farthest later vertex whose
/// segment keeps `radius` of clearance.
fn taut(clearance: &Map2<f64>, radius: f64, route: &[[f64; 2]]) -> Vec<[f64; 2]> {
    let step = clearance.resolution / 2.0;
    let mut kept = vec![route[0]];
    let mut at = 0;
    while at + 1 < route.len() {
        at = (at + 1..route.len())
            .rev()
            .find(|&j| j == at + 1 || segment_min_distance(clearance, route[at], route[j], step) >= radius)
            .expect("the range is not empty");
        kept.push(route[at]);
    }
    kept
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::planner::clearance;

    fn room(walls: &[(usize, usize)]) -> Map2<f64> {
        let mut occupied = Map2::filled([0.0, 0.0], 0.05, 100, 60, false);
        for ix in 0..100 {
            occupied.set(ix, 0, true);
            occupied.set(ix, 59, true);
        }
        for iy in 0..60 {
            occupied.set(0, iy, true);
            occupied.set(99, iy, true);
        }
        for &(ix, iy) in walls {
            occupied.set(ix, iy, true);
        }
        clearance(&occupied)
    }

    #[test]
    fn in_open_space_it_is_the_straight_line() {
        let map = room(&[]);
        let (a, b) = ([0.8, 0.9], [4.1, 2.2]);
        let d = geodesic_distance(&map, 0.2, a, b).unwrap();
        assert!((d - (3.3f64).hypot(1.3)).abs() < 1e-9, "{d}");
    }

    #[test]
    fn a_wall_forces_the_detour_around_its_end() {
        // A wall at x = 2.5 m from y = 0 up to y = 2.0 m (cells 0..40); the room is 3 m deep.
        let wall: Vec<(usize, usize)> = (0..40).map(|iy| (50, iy)).collect();
        let map = room(&wall);
        let (a, b, r) = ([1.0, 0.5], [4.0, 0.5], 0.2);
        let d = geodesic_distance(&map, r, a, b).unwrap();
        // Any route passes above the wall's end with the disc's clearance: at least the two
        // straight legs to the point (2.525, 2.0 + r) just above the wall; and the route over
        // (2.525, 2.0 + r + 0.1) keeps clearance, so the distance is below that one.
        let leg = |p: [f64; 2], q: [f64; 2]| (p[0] - q[0]).hypot(p[1] - q[1]);
        let lower = leg(a, [2.525, 2.0 + r]) + leg([2.525, 2.0 + r], b);
        let upper = leg(a, [2.525, 2.35]) + leg([2.525, 2.35], b);
        assert!(d > lower - 0.05 && d < upper, "{lower} < {d} < {upper}");
        assert!(d > leg(a, b) + 1.4, "{d}");
    }

    #[test]
    fn the_route_runs_from_start_to_goal_with_clearance_around_the_wall() {
        let map = room(&[]);
        assert_eq!(geodesic_route(&map, 0.2, [0.8, 0.9], [4.1, 2.2]), Some(vec![[0.8, 0.9], [4.1, 2.2]]));
        let wall: Vec<(usize, usize)> = (0..40).map(|iy| (50, iy)).collect();
        let map = room(&wall);
        let (a, b, r) = ([1.0, 0.5], [4.0, 0.5], 0.2);
        let route = geodesic_route(&map, r, a, b).unwrap();
        assert_eq!((route[0], *route.last().unwrap()), (a, b));
        assert!(route.iter().any(|p| p[1] > 2.0 + r - 0.05), "over the wall's end: {route:?}");
        for w in route.windows(2) {
            assert!(segment_min_distance(&map, w[0], w[1], 0.025) >= r, "{w:?}");
        }
        let length: f64 = route.windows(2).map(|w| (w[1][0] - w[0][0]).hypot(w[1][1] - w[0][1])).sum();
        assert_eq!(Some(length), geodesic_distance(&map, r, a, b));
    }

    #[test]
    fn unreachable_and_blocked_points_have_no_distance() {
        let wall: Vec<(usize, usize)> = (0..60).map(|iy| (50, iy)).collect();
        let map = room(&wall);
        assert_eq!(geodesic_distance(&map, 0.2, [1.0, 1.0], [4.0, 1.0]), None);
        assert_eq!(geodesic_distance(&map, 0.2, [1.0, 1.0], [2.52, 1.0]), None);
        assert_eq!(geodesic_distance(&map, 0.2, [1.0, 1.0], [9.0, 1.0]), None);
        assert_eq!(geodesic_distance(&map, 0.2, [1.0, 1.0], [1.0, 1.0]), Some(0.0));
    }
}
