//! A* over a weighted graph with an admissible heuristic (networkx's `astar_path` semantics:
//! the open set is a heap of `(g + h, insertion counter)`, ties go to the earlier insertion,
//! explored nodes are skipped, a node is re-queued only for a strictly better `g`).

use std::cmp::Ordering;
use std::collections::BinaryHeap;

/// A shortest path: node indices from start to goal and its total cost.
#[derive(Debug, Clone, PartialEq)]
pub struct GraphPath {
    pub nodes: Vec<usize>,
    pub cost: f64,
}

#[derive(PartialEq)]
struct Open {
    f: f64,
    counter: u64,
    node: usize,
}

impl Eq for Open {}

impl Ord for Open {
    /// Reversed for a min-heap on `(f, counter)`.
    fn cmp(&self, other: &Self) -> Ordering {
        other.f.total_cmp(&self.f).then_with(|| other.counter.cmp(&self.counter))
    }
}

impl PartialOrd for Open {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}

/// Reusable A* buffers for graphs of up to `n` nodes.
#[derive(Debug, Clone, Default)]
pub struct AStar {
    g: Vec<f64>,
    parent: Vec<usize>,
    explored: Vec<bool>,
}

impl AStar {
    /// Shortest path from `start` to `goal`. `neighbours(n, visit)` calls `visit(m, w)` for each
    /// edge `n → m` of cost `w ≥ 0`; `heuristic(n)` must not overestimate the cost to `goal`.
    /// `None` when the goal is unreachable.
    pub fn search(
        &mut self,
        n: usize,
        start: usize,
        goal: usize,
        mut neighbours: impl FnMut(usize, &mut dyn FnMut(usize, f64)),
        heuristic: impl Fn(usize) -> f64,
    ) -> Option<GraphPath> {
        self.g.clear();
        self.g.resize(n, f64::INFINITY);
        self.parent.clear();
        self.parent.resize(n, usize::MAX);
        self.explored.clear();
        self.explored.resize(n, false);
        let mut open = BinaryHeap::new();
        let mut counter = 0;
        self.g[start] = 0.0;
        open.push(Open { f: heuristic(start), counter, node: start });
        while let Some(Open { node, .. }) = open.pop() {
            if node == goal {
                let mut nodes = vec![goal];
                while *nodes.last().expect("non-empty") != start {
                    nodes.push(self.parent[*nodes.last().expect("non-empty")]);
                }
                nodes.reverse();
                return Some(GraphPath { nodes, cost: self.g[goal] });
            }
            if self.explored[node] {
                continue;
            }
            self.explored[node] = true;
            let g_node = self.g[node];
            let (g, parent, explored) = (&mut self.g, &mut self.parent, &self.explored);
            neighbours(node, &mut |next, w| {
                let candidate = g_node + w;
                if !explored[next] && candidate < g[next] {
                    g[next] = candidate;
                    parent[next] = node;
                    counter += 1;
                    open.push(Open { f: candidate + heuristic(next), counter, node: next });
                }
            });
        }
        None
    }
}
