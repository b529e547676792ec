//! The roadmap `G = (V, E)`: nodes on a jittered grid, edges between nearby nodes, and A* over it
//! with the paper's clearance-penalised edge cost
//! `w(e) = ‖p_i − p_j‖ + λ · max(0, d_pref − d_min(e))`.
//!
//! Nodes cover the whole map; which edges exist is decided by a distance field at planning time:
//! an edge is usable when the distance field along its segment stays at or above the edge
//! clearance. With the known map's field (unknown = free) this is the paper's roadmap filtered by
//! `M_known`; with the true map's field it is the privileged planner.

use super::astar::{AStar, GraphPath};
use super::map2::Map2;
use crate::rng::Rng;

/// An undirected roadmap edge.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Edge {
    pub a: usize,
    pub b: usize,
    pub length: f64,
}

/// What the roadmap needs to know to plan.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EdgeRules {
    /// Minimum distance-field value along a usable edge, metres.
    pub clearance: f64,
    /// `λ`: cost per metre of clearance below `d_pref`.
    pub penalty: f64,
    /// `d_pref`: preferred clearance, metres.
    pub preferred: f64,
    /// Links from the start and to the goal reach nodes up to this far, metres.
    pub link_radius: f64,
}

#[derive(Debug, Clone)]
pub struct Roadmap {
    pub nodes: Vec<[f64; 2]>,
    pub edges: Vec<Edge>,
    /// Edge indices at each node.
    pub adjacency: Vec<Vec<usize>>,
    /// The map cells the distance samples of edge `e` fall in are
    /// `edge_cells[edge_cell_start[e]..edge_cell_start[e + 1]]` (`u32::MAX`: outside the map).
    edge_cells: Vec<u32>,
    edge_cell_start: Vec<usize>,
    /// The jittered grid: node `iy · grid.0 + ix` started at grid cell `(ix, iy)` of `spacing`
    /// metres from `origin`.
    grid: (usize, usize),
    spacing: f64,
    origin: [f64; 2],
    /// Spacing of distance samples along segments, metres.
    pub sample_step: f64,
}

/// What planning on a roadmap changes: each edge's `d_min(e)` under the distance field last
/// given to [`Roadmap::update_clearance`], and the A* buffers. One per episode; the roadmap
/// itself is shared.
#[derive(Debug, Clone, Default)]
pub struct RoadmapState {
    pub edge_min_distance: Vec<f64>,
    astar: AStar,
}

/// Minimum of `distance` sampled along `a → b` every `step` metres, endpoints included; 0 when a
/// sample leaves the map.
pub fn segment_min_distance(distance: &Map2<f64>, a: [f64; 2], b: [f64; 2], step: f64) -> f64 {
    let length = (b[0] - a[0]).hypot(b[1] - a[1]);
    let n = (length / step).ceil().max(1.0) as usize;
    let mut min = f64::INFINITY;
    for i in 0..=n {
        let f = i as f64 / n as f64;
        match distance.at([a[0] + f * (b[0] - a[0]), a[1] + f * (b[1] - a[1])]) {
            Some(d) => min = min.min(d),
            None => return 0.0,
        }
    }
    min
}

/// Distance from point `c` to the segment `p → q`.
pub fn segment_point_distance(p: [f64; 2], q: [f64; 2], c: [f64; 2]) -> f64 {
    let (dx, dy) = (q[0] - p[0], q[1] - p[1]);
    let len2 = dx * dx + dy * dy;
    let t = if len2 > 0.0 { (((c[0] - p[0]) * dx + (c[1] - p[1]) * dy) / len2).clamp(0.0, 1.0) } else { 0.0 };
    (p[0] + t * dx - c[0]).hypot(p[1] + t * dy - c[1])
}

/// The minimum of `distance` along the straight segment `p → q` (samples every `step` metres),
/// or `None` when it drops below `clearance`. `d_p` (`d_q`) relaxes the clearance for the first
/// (last) `clearance` metres to `0.99 · d_p`: an end that is itself that close to an obstacle
/// (the robot is already there) may be left or reached, but the rest keeps the clearance.
pub fn clear_segment(
    distance: &Map2<f64>,
    p: [f64; 2],
    q: [f64; 2],
    clearance: f64,
    d_p: Option<f64>,
    d_q: Option<f64>,
    step: f64,
) -> Option<f64> {
    let length = (p[0] - q[0]).hypot(p[1] - q[1]);
    let n = (length / step).ceil().max(1.0) as usize;
    let mut d_min = f64::INFINITY;
    for i in 0..=n {
        let f = i as f64 / n as f64;
        let d = distance.at([p[0] + f * (q[0] - p[0]), p[1] + f * (q[1] - p[1])]).unwrap_or(0.0);
        let mut threshold = clearance;
        if let Some(d_p) = d_p.filter(|_| f * length < clearance) {
            threshold = threshold.min(d_p * 0.99);
        }
        if let Some(d_q) = d_q.filter(|_| (1.0 - f) * length < clearance) {
            threshold = threshold.min(d_q * 0.99);
        }
        if d < threshold {
            return None;
        }
        d_min = d_min.min(d);
    }
    Some(d_min)
}

/// Cost of a straight link `p → q` under the paper's edge cost, or `None` when it is not clear
/// (see [`clear_segment`] for `d_p` and `d_q`).
pub fn link_cost(
    distance: &Map2<f64>,
    p: [f64; 2],
    q: [f64; 2],
    d_p: Option<f64>,
    d_q: Option<f64>,
    rules: &EdgeRules,
    step: f64,
) -> Option<f64> {
    let d_min = clear_segment(distance, p, q, rules.clearance, d_p, d_q, step)?;
    Some(Roadmap::edge_cost((p[0] - q[0]).hypot(p[1] - q[1]), d_min, rules))
}

impl Roadmap {
    /// Nodes on a grid of `spacing` metres over the extent of `map`, each jittered by up to
    /// `jitter · spacing / 2` per axis; edges between every pair closer than `connect_radius`.
    /// `sample_step` is the spacing of distance samples along edges; distance fields given to
    /// [`Roadmap::update_clearance`] must have `map`'s geometry.
    pub fn sample<T>(
        map: &Map2<T>,
        spacing: f64,
        jitter: f64,
        connect_radius: f64,
        sample_step: f64,
        rng: &mut Rng,
    ) -> Self {
        let [x0, y0, x1, y1] = map.bounds();
        let (nx, ny) = (((x1 - x0) / spacing).floor() as usize, ((y1 - y0) / spacing).floor() as usize);
        let mut nodes = Vec::with_capacity(nx * ny);
        for iy in 0..ny {
            for ix in 0..nx {
                let half = jitter * spacing / 2.0;
                let x = x0 + (ix as f64 + 0.5) * spacing + rng.range(-half, half);
                let y = y0 + (iy as f64 + 0.5) * spacing + rng.range(-half, half);
                nodes.push([x, y]);
            }
        }
        // Nodes sit in grid buckets of `spacing`, so neighbours are within `reach` buckets.
        let reach = (connect_radius / spacing).ceil() as isize + 1;
        let mut edges = Vec::new();
        let mut adjacency = vec![Vec::new(); nodes.len()];
        for a in 0..nodes.len() {
            let (ax, ay) = ((a % nx) as isize, (a / nx) as isize);
            for dy in -reach..=reach {
                for dx in -reach..=reach {
                    let (bx, by) = (ax + dx, ay + dy);
                    if bx < 0 || by < 0 || bx >= nx as isize || by >= ny as isize {
                        continue;
                    }
                    let b = by as usize * nx + bx as usize;
                    if b <= a {
                        continue;
                    }
                    let length = (nodes[a][0] - nodes[b][0]).hypot(nodes[a][1] - nodes[b][1]);
                    if length < connect_radius {
                        adjacency[a].push(edges.len());
                        adjacency[b].push(edges.len());
                        edges.push(Edge { a, b, length });
                    }
                }
            }
        }
        let (mut edge_cells, mut edge_cell_start) = (Vec::new(), vec![0]);
        for e in &edges {
            let (p, q) = (nodes[e.a], nodes[e.b]);
            let n = (e.length / sample_step).ceil().max(1.0) as usize;
            for i in 0..=n {
                let f = i as f64 / n as f64;
                let cell = match map.cell_of([p[0] + f * (q[0] - p[0]), p[1] + f * (q[1] - p[1])]) {
                    Some((ix, iy)) => (iy * map.width + ix) as u32,
                    None => u32::MAX,
                };
                if edge_cells.len() == *edge_cell_start.last().expect("non-empty")
                    || edge_cells.last() != Some(&cell)
                {
                    edge_cells.push(cell);
                }
            }
            edge_cell_start.push(edge_cells.len());
        }
        Self {
            nodes,
            edges,
            adjacency,
            edge_cells,
            edge_cell_start,
            grid: (nx, ny),
            spacing,
            origin: [x0, y0],
            sample_step,
        }
    }

    /// Indices of the nodes within `radius` of `p`.
    pub fn nodes_near(&self, p: [f64; 2], radius: f64) -> impl Iterator<Item = usize> + '_ {
        let (nx, ny) = self.grid;
        // A node is at most half a spacing (jitter) from its grid cell's centre.
        let reach = (radius / self.spacing).ceil() as isize + 1;
        let cx = ((p[0] - self.origin[0]) / self.spacing).floor() as isize;
        let cy = ((p[1] - self.origin[1]) / self.spacing).floor() as isize;
        let (x0, x1) = ((cx - reach).max(0), (cx + reach).min(nx as isize - 1));
        let (y0, y1) = ((cy - reach).max(0), (cy + reach).min(ny as isize - 1));
        (y0..=y1).flat_map(move |y| (x0..=x1).map(move |x| y as usize * nx + x as usize)).filter(move |&i| {
            let q = self.nodes[i];
            (q[0] - p[0]).hypot(q[1] - p[1]) < radius
        })
    }

    /// A fresh planning state: no edge usable until [`Roadmap::update_clearance`].
    pub fn state(&self) -> RoadmapState {
        RoadmapState { edge_min_distance: vec![0.0; self.edges.len()], astar: AStar::default() }
    }

    /// Recomputes `d_min(e)` in `state` from `distance` for the edges whose bounding box meets
    /// `region` (`[x0, y0, x1, y1]` metres), or for all edges when `region` is `None`.
    pub fn update_clearance(&self, state: &mut RoadmapState, distance: &Map2<f64>, region: Option<[f64; 4]>) {
        for (e, edge) in self.edges.iter().enumerate() {
            let (a, b) = (self.nodes[edge.a], self.nodes[edge.b]);
            if let Some([x0, y0, x1, y1]) = region
                && (a[0].max(b[0]) < x0 || a[0].min(b[0]) > x1 || a[1].max(b[1]) < y0 || a[1].min(b[1]) > y1)
            {
                continue;
            }
            let cells = &self.edge_cells[self.edge_cell_start[e]..self.edge_cell_start[e + 1]];
            state.edge_min_distance[e] = cells
                .iter()
                .map(|&c| if c == u32::MAX { 0.0 } else { distance.cells[c as usize] })
                .fold(f64::INFINITY, f64::min);
        }
    }

    /// The paper's edge cost for an edge of `length` with minimum clearance `d_min`.
    pub fn edge_cost(length: f64, d_min: f64, rules: &EdgeRules) -> f64 {
        length + rules.penalty * (rules.preferred - d_min).max(0.0)
    }

    /// A* from `start` to `goal` over the edges usable in `state` (the field last given to
    /// `update_clearance`); `distance` is that field, used for the start and goal links. Edges
    /// and links passing within a `blocked` disc (centre, radius) are unusable. Returns the
    /// waypoints (start and goal included) and the path cost.
    #[allow(clippy::too_many_arguments)]
    pub fn plan(
        &self,
        state: &mut RoadmapState,
        start: [f64; 2],
        goal: [f64; 2],
        distance: &Map2<f64>,
        rules: &EdgeRules,
        blocked: &[([f64; 2], f64)],
    ) -> Option<(Vec<[f64; 2]>, f64)> {
        let n = self.nodes.len();
        let crosses_blocked =
            |p: [f64; 2], q: [f64; 2]| blocked.iter().any(|&(c, r)| segment_point_distance(p, q, c) < r);
        let edge_blocked: Vec<bool> = if blocked.is_empty() {
            Vec::new()
        } else {
            self.edges.iter().map(|e| crosses_blocked(self.nodes[e.a], self.nodes[e.b])).collect()
        };
        let (s, g) = (n, n + 1);
        let link = |p: [f64; 2], q: [f64; 2], d_p: Option<f64>, d_q: Option<f64>| {
            if crosses_blocked(p, q) {
                return None;
            }
            link_cost(distance, p, q, d_p, d_q, rules, self.sample_step)
        };
        let (d_start, d_goal) = (distance.at(start).unwrap_or(0.0), distance.at(goal).unwrap_or(0.0));
        let near = |p: [f64; 2]| self.nodes_near(p, rules.link_radius);
        let start_links: Vec<(usize, f64)> = near(start)
            .filter_map(|i| link(start, self.nodes[i], Some(d_start), None).map(|w| (i, w)))
            .collect();
        let mut goal_links = vec![f64::INFINITY; n];
        for i in near(goal) {
            if let Some(w) = link(self.nodes[i], goal, None, Some(d_goal)) {
                goal_links[i] = w;
            }
        }
        let direct = link(start, goal, Some(d_start), Some(d_goal));
        let point = |i: usize| {
            if i == s {
                start
            } else if i == g {
                goal
            } else {
                self.nodes[i]
            }
        };
        let (nodes, edges, adjacency, d_min) =
            (&self.nodes, &self.edges, &self.adjacency, &state.edge_min_distance);
        let neighbours = |u: usize, visit: &mut dyn FnMut(usize, f64)| {
            if u == s {
                for &(i, w) in &start_links {
                    visit(i, w);
                }
                if let Some(w) = direct {
                    visit(g, w);
                }
                return;
            }
            if u >= n {
                return;
            }
            for &e in &adjacency[u] {
                if d_min[e] >= rules.clearance && !edge_blocked.get(e).copied().unwrap_or(false) {
                    let edge = edges[e];
                    let other = if edge.a == u { edge.b } else { edge.a };
                    visit(other, Self::edge_cost(edge.length, d_min[e], rules));
                }
            }
            if goal_links[u].is_finite() {
                visit(g, goal_links[u]);
            }
        };
        let heuristic = |i: usize| {
            let p = if i == s {
                start
            } else if i == g {
                goal
            } else {
                nodes[i]
            };
            (p[0] - goal[0]).hypot(p[1] - goal[1])
        };
        let GraphPath { nodes: path, cost } = state.astar.search(n + 2, s, g, neighbours, heuristic)?;
        Some((path.into_iter().map(point).collect(), cost))
    }
}
