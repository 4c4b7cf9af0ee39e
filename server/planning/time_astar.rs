//! A* for the time objective (issue 14 item 3) on the weight map's 8-connected graph: a move
//! costs its follower time ([`MoveSpeeds`]) times the clearance factor `1 + w / 10` of the cell
//! it enters; the heuristic is the shortest grid path at the fastest move anywhere
//! ([`MoveSpeeds::lower_bound_s`]), admissible and consistent, so the path is optimal on the
//! graph.
//!
//! Costs are real numbers of seconds, so this is a plain A* with a binary heap keyed by the bits
//! of `f` (for non-negative floats the bit patterns order as the numbers do) and a closed set,
//! with reusable buffers and a generation stamp instead of clearing them. The distance search
//! ([`super::astar`]) has integer costs and a bucket queue; this one trades that speed for real
//! costs (`cargo bench --bench planning -- objective` compares the two).
//!
//! Pure: imports nothing from tokio, axum, serialport or wgpu.

use std::cmp::Reverse;
use std::collections::BinaryHeap;

use super::astar::Unreachable;
use super::grid_spec::Cell;
use super::time_objective::MoveSpeeds;
use super::weight_map::WeightMap;

/// What a successful search found (the path goes into the caller's buffer).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TimeSearchStats {
    /// Path cost: the follower time with the clearance factors [s].
    pub cost_s: f64,
    /// Nodes expanded (the goal's moves are not generated).
    pub expanded: u32,
}

/// Search state, kept between searches.
#[derive(Debug, Default)]
pub struct TimeAStar {
    g: Vec<f64>,
    parent: Vec<u32>,
    /// The search that last wrote `g` and `parent` of a node.
    seen: Vec<u32>,
    /// The search that closed a node.
    closed: Vec<u32>,
    generation: u32,
    heap: BinaryHeap<Reverse<(u64, u32)>>,
}

impl TimeAStar {
    pub fn new() -> Self {
        Self::default()
    }

    /// The quickest path from `start` to `goal` (both walkable) into `path`, start and goal
    /// included.
    pub fn search(
        &mut self,
        map: &WeightMap,
        speeds: &MoveSpeeds,
        start: Cell,
        goal: Cell,
        path: &mut Vec<Cell>,
    ) -> Result<TimeSearchStats, Unreachable> {
        path.clear();
        let n = map.node_count();
        if self.g.len() != n {
            self.g = vec![0.0; n];
            self.parent = vec![0; n];
            self.seen = vec![0; n];
            self.closed = vec![0; n];
            self.generation = 0;
        }
        self.generation = self.generation.wrapping_add(1);
        if self.generation == 0 {
            self.seen.fill(0);
            self.closed.fill(0);
            self.generation = 1;
        }
        let generation = self.generation;
        let h = |c: Cell| speeds.lower_bound_s(c.i.abs_diff(goal.i), c.j.abs_diff(goal.j));
        let (s, t) = (map.index(start), map.index(goal));
        self.heap.clear();
        self.g[s] = 0.0;
        self.parent[s] = s as u32;
        self.seen[s] = generation;
        self.heap.push(Reverse((h(start).to_bits(), s as u32)));
        let mut expanded = 0u32;
        while let Some(Reverse((_, node))) = self.heap.pop() {
            let node = node as usize;
            if self.closed[node] == generation {
                continue;
            }
            self.closed[node] = generation;
            if node == t {
                let mut k = t;
                path.push(goal);
                while k != s {
                    k = self.parent[k] as usize;
                    path.push(map.cell(k));
                }
                path.reverse();
                return Ok(TimeSearchStats {
                    cost_s: self.g[t],
                    expanded,
                });
            }
            expanded += 1;
            let cell = map.cell(node);
            let g = self.g[node];
            let mut moves = map.legal_moves(node);
            while moves != 0 {
                let d = moves.trailing_zeros() as usize;
                moves &= moves - 1;
                let m = map.neighbour(node, d);
                if self.closed[m] == generation {
                    continue;
                }
                // The move's weight factor, 1 + w / 10: its tenths over the free move's.
                let free = if d < 4 { 100.0 } else { 140.0 };
                let cost = speeds.move_time_s(cell, d) * map.move_cost(m, d) as f64 / free;
                let candidate = g + cost;
                if self.seen[m] != generation || candidate < self.g[m] {
                    self.seen[m] = generation;
                    self.g[m] = candidate;
                    self.parent[m] = node as u32;
                    let f = candidate + h(map.cell(m));
                    self.heap.push(Reverse((f.to_bits(), m as u32)));
                }
            }
        }
        Err(Unreachable { expanded })
    }
}

#[cfg(test)]
mod tests {
    use std::sync::Arc;

    use nalgebra::Vector2;

    use super::*;
    use crate::geometry::RigPointUm;
    use crate::planning::grid_spec::{GridBounds, GridSpec};
    use crate::planning::time_objective::{SpeedField, TimeModel};

    /// Fast in a band y > 300 um (1000 um/s), slow below (100 um/s).
    #[derive(Debug)]
    struct Lane;

    impl SpeedField for Lane {
        fn speed_along(&self, p: RigPointUm, _d: Vector2<f64>) -> Option<f64> {
            Some(if p.y > 300.0 { 1000.0 } else { 100.0 })
        }
    }

    /// Brute force: Dijkstra over the same graph and costs, no heuristic.
    fn dijkstra(map: &WeightMap, speeds: &MoveSpeeds, start: Cell, goal: Cell) -> f64 {
        let mut best = vec![f64::INFINITY; map.node_count()];
        let mut heap = BinaryHeap::new();
        best[map.index(start)] = 0.0;
        heap.push(Reverse((0f64.to_bits(), map.index(start))));
        while let Some(Reverse((bits, n))) = heap.pop() {
            let g = f64::from_bits(bits);
            if g > best[n] {
                continue;
            }
            if n == map.index(goal) {
                return g;
            }
            let mut moves = map.legal_moves(n);
            while moves != 0 {
                let d = moves.trailing_zeros() as usize;
                moves &= moves - 1;
                let m = map.neighbour(n, d);
                let free = if d < 4 { 100.0 } else { 140.0 };
                let c = g + speeds.move_time_s(map.cell(n), d) * map.move_cost(m, d) as f64 / free;
                if c < best[m] {
                    best[m] = c;
                    heap.push(Reverse((c.to_bits(), m)));
                }
            }
        }
        f64::INFINITY
    }

    #[test]
    fn the_quick_path_detours_through_the_fast_lane_and_is_optimal() {
        let grid = GridSpec::new(
            GridBounds {
                x_min_um: 0.0,
                y_min_um: 0.0,
                x_max_um: 1000.0,
                y_max_um: 500.0,
            },
            40,
            20,
        )
        .unwrap();
        let mut map = WeightMap::new(grid, 100);
        let model = TimeModel {
            field: Arc::new(Lane),
            cruise_um_s: 1e4,
            margin: 1.0,
        };
        let speeds = MoveSpeeds::new(&model, &grid);
        let (start, goal) = (Cell::new(1, 2), Cell::new(38, 2));
        let mut path = Vec::new();
        let mut search = TimeAStar::new();
        let stats = search
            .search(&map, &speeds, start, goal, &mut path)
            .unwrap();
        // Up into the lane (y > 300 um: rows 12 and above) and back down: far quicker than the
        // 925 um straight along y = 62.5 um at 100 um/s (9.25 s): about 2 x 2.5 s up and down,
        // 0.9 s along the lane.
        assert!(path.iter().any(|c| c.j >= 12), "{path:?}");
        assert!(stats.cost_s < 925.0 / 100.0 * 0.7, "{}", stats.cost_s);
        assert!((stats.cost_s - dijkstra(&map, &speeds, start, goal)).abs() < 1e-9);
        // With obstacles, still the optimum (and the buffers are reused).
        map.rebuild(&[crate::planning::Circle {
            x_um: 500.0,
            y_um: 350.0,
            radius_um: 80.0,
            boundary_um: 40.0,
        }]);
        let stats = search
            .search(&map, &speeds, start, goal, &mut path)
            .unwrap();
        assert!((stats.cost_s - dijkstra(&map, &speeds, start, goal)).abs() < 1e-9);
        assert!(
            map.path_cost_tenths(&path).is_some(),
            "every step a legal move"
        );
    }
}
