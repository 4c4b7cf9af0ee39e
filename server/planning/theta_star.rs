//! Any-angle search, Theta*-style (beyond the thesis; Nash, Daniel, Koenig and Felner, "Theta*:
//! Any-angle path planning on grids", 2007): A* on the same graph, but a node may take its
//! parent's parent as its own parent when the straight segment between them is clear, so paths
//! bend only where obstacles make them.
//!
//! Costs are the weight map's segment costs (see `weight_map`), in tenths. Each relaxation takes
//! the cheaper of the grid move and the shortcut from the grandparent (not the shortcut alone, as
//! in the original), and the heuristic `100 L(di, dj)` is consistent for both kinds of step.
//! Together these keep the A* argument intact: every node is closed with a cost no higher than
//! its grid shortest distance, so the any-angle path never costs more than the optimal A* path.
//!
//! Slower than A*: every relaxation tests a line of sight, O(segment length + obstacles). Meant
//! for the default 64 x 48 grid.
//!
//! Pure: imports nothing from tokio, axum, serialport or wgpu.

use std::cmp::Ordering;
use std::collections::BinaryHeap;

use super::astar::Unreachable;
use super::grid_spec::Cell;
use super::weight_map::{segment_length_cells, WeightMap};

/// What a successful any-angle search found; the waypoints go into the caller's buffer.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AnyAngleStats {
    /// Cost of the polyline [tenths].
    pub cost_tenths: f64,
    /// Nodes whose moves were generated.
    pub expanded: u32,
}

#[derive(Clone, Copy, Debug, Default)]
struct NodeState {
    g: f64,
    parent: u32,
    stamp: u32,
}

#[derive(Clone, Copy, Debug, PartialEq)]
struct Entry {
    /// Bits of the non-negative f64 f: their integer order is the numeric order.
    key: u64,
    node: u32,
}

impl Eq for Entry {}

impl Ord for Entry {
    fn cmp(&self, other: &Self) -> Ordering {
        other.key.cmp(&self.key)
    }
}

impl PartialOrd for Entry {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}

/// Reusable any-angle search state.
#[derive(Debug, Default)]
pub struct ThetaStar {
    nodes: Vec<NodeState>,
    generation: u32,
    heap: BinaryHeap<Entry>,
}

impl ThetaStar {
    pub fn new() -> Self {
        ThetaStar::default()
    }

    /// Any-angle path from `start` to `goal`, its waypoints (start, corners, goal) into `path`.
    pub fn search(
        &mut self,
        map: &WeightMap,
        start: Cell,
        goal: Cell,
        path: &mut Vec<Cell>,
    ) -> Result<AnyAngleStats, Unreachable> {
        path.clear();
        if !map.is_walkable(start) || !map.is_walkable(goal) {
            return Err(Unreachable { expanded: 0 });
        }
        if self.nodes.len() != map.node_count() {
            self.nodes.clear();
            self.nodes.resize(map.node_count(), NodeState::default());
            self.generation = 0;
        }
        if self.generation >= u32::MAX / 2 - 1 {
            self.nodes.fill(NodeState::default());
            self.generation = 0;
        }
        self.generation += 1;
        let (open, closed) = (2 * self.generation, 2 * self.generation + 1);
        self.heap.clear();
        let (s, t) = (map.index(start), map.index(goal));
        let h = |c: Cell| -> f64 {
            100.0 * segment_length_cells(c.i as i64 - goal.i as i64, c.j as i64 - goal.j as i64)
        };
        self.nodes[s] = NodeState {
            g: 0.0,
            parent: s as u32,
            stamp: open,
        };
        self.heap.push(Entry {
            key: h(start).to_bits(),
            node: s as u32,
        });
        let mut expanded = 0u32;
        while let Some(e) = self.heap.pop() {
            let n = e.node as usize;
            if self.nodes[n].stamp == closed {
                continue;
            }
            self.nodes[n].stamp = closed;
            if n == t {
                let cost = self.nodes[t].g;
                let mut k = t;
                while k != s {
                    path.push(map.cell(k));
                    k = self.nodes[k].parent as usize;
                }
                path.push(start);
                path.reverse();
                return Ok(AnyAngleStats {
                    cost_tenths: cost,
                    expanded,
                });
            }
            expanded += 1;
            let here = self.nodes[n];
            let p = here.parent as usize;
            let p_cell = map.cell(p);
            let p_g = self.nodes[p].g;
            let nodes = &mut self.nodes;
            let heap = &mut self.heap;
            map.for_each_neighbour(n, |m, cost, _| {
                if nodes[m].stamp == closed {
                    return;
                }
                let m_cell = map.cell(m);
                let mut best_g = here.g + cost as f64;
                let mut best_parent = n;
                if p != n && map.line_clear(p_cell, m_cell) {
                    let via = p_g + map.segment_cost(p_cell, m_cell);
                    // Ties go to the shortcut: fewer corners for the same cost.
                    if via <= best_g + 1e-9 {
                        best_g = via;
                        best_parent = p;
                    }
                }
                let ms = &mut nodes[m];
                if ms.stamp == open && best_g >= ms.g {
                    return;
                }
                *ms = NodeState {
                    g: best_g,
                    parent: best_parent as u32,
                    stamp: open,
                };
                heap.push(Entry {
                    key: (best_g + h(m_cell)).to_bits(),
                    node: m as u32,
                });
            });
        }
        Err(Unreachable { expanded })
    }
}
