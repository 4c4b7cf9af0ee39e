//! A* on the weight map's 8-connected graph (thesis Part II III-B, `PathPlanner::FindPath`).
//!
//! Built to replan every frame: all per-node state sits in one flat array that is reused between
//! searches and never cleared (a generation stamp tells this search's nodes from stale ones), and
//! closed nodes are skipped lazily instead of being removed from the open list. The heuristic and
//! the open list are type parameters, so each combination gets its own monomorphised loop:
//!
//! - consistent heuristics (octile, Chebyshev): a **bucket queue** on the integer `f`. With
//!   consistent `h`, the `f` of every open node lies within one move cost plus one heuristic step
//!   of the smallest (at most 3710 + 140 tenths with weights up to 255), and all costs are even,
//!   so 2048 circular buckets of `f / 2` hold them all; push and pop are O(1). Within a bucket the
//!   newest node comes first, which favours nodes nearer the goal on ties.
//! - the others (Manhattan, Euclidean): a binary heap of 16-byte entries keyed `f << 18 | h` (ties
//!   to the node nearer the goal).
//!
//! With a consistent heuristic (octile, Chebyshev) the returned path is optimal on the graph.
//! Nodes are reopened when a cheaper way to them turns up, so an inconsistent heuristic
//! (Euclidean's rounding, Manhattan's overestimate) still terminates with a valid path.
//!
//! Pure: imports nothing from tokio, axum, serialport or wgpu.

use std::cmp::Ordering;
use std::collections::BinaryHeap;

use super::grid_spec::Cell;
use super::heuristic::{self, Heuristic};
use super::weight_map::{WeightMap, DIRECTIONS};

/// What a successful search found (the path itself goes into the caller's buffer).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SearchStats {
    /// Path cost [tenths of the thesis's units].
    pub cost_tenths: u64,
    /// Nodes whose moves were generated (the goal's are not).
    pub expanded: u32,
}

/// The goal could not be reached; `expanded` nodes were searched to find that out.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Unreachable {
    pub expanded: u32,
}

/// Eight bytes per node: the cost so far and a tag `stamp << 3 | direction from the parent`,
/// where the stamp is `2 * generation` while open and `2 * generation + 1` once closed (older
/// stamps mean "not seen in this search").
#[derive(Clone, Copy, Debug, Default)]
struct NodeState {
    g: u32,
    tag: u32,
}

/// Generations before the stamps wrap and the node array is cleared once.
const MAX_GENERATION: u32 = (1 << 28) - 2;

/// What the open list stores: the node and its cell (so no division per expansion).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct Queued {
    node: u32,
    i: u16,
    j: u16,
}

/// The open list, behind the two implementations of the module doc.
trait OpenList {
    /// Empty the list before a search whose start has `f = first_f`.
    fn reset(&mut self, first_f: u32);
    fn push(&mut self, f: u32, h: u32, q: Queued);
    fn pop(&mut self) -> Option<Queued>;
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct HeapEntry {
    key: u64,
    q: Queued,
}

impl Ord for HeapEntry {
    #[inline(always)]
    fn cmp(&self, other: &Self) -> Ordering {
        // BinaryHeap is a max-heap: reverse for the smallest key first.
        other.key.cmp(&self.key)
    }
}

impl PartialOrd for HeapEntry {
    #[inline(always)]
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}

impl OpenList for BinaryHeap<HeapEntry> {
    fn reset(&mut self, _first_f: u32) {
        self.clear();
    }

    #[inline(always)]
    fn push(&mut self, f: u32, h: u32, q: Queued) {
        BinaryHeap::push(
            self,
            HeapEntry {
                key: ((f as u64) << 18) | h as u64,
                q,
            },
        );
    }

    #[inline(always)]
    fn pop(&mut self) -> Option<Queued> {
        BinaryHeap::pop(self).map(|e| e.q)
    }
}

/// Circular buckets of `f / 2` (module doc), each a LIFO list threaded through one pool of
/// entries: a push appends to the pool and relinks the bucket head, a pop unlinks it. Kept to
/// the fields the loop needs, so they stay in registers.
#[derive(Debug)]
struct BucketQueue {
    /// Index into `pool` of each bucket's newest entry, `NONE` when empty.
    heads: Vec<u32>,
    /// Entries with the index of the next (older) entry of the same bucket.
    pool: Vec<(Queued, u32)>,
    /// Smallest `f / 2` that may still be queued.
    cursor: u32,
}

const BUCKETS: usize = 2048;
const NONE: u32 = u32::MAX;

impl Default for BucketQueue {
    fn default() -> Self {
        BucketQueue {
            heads: vec![NONE; BUCKETS],
            pool: Vec::new(),
            cursor: 0,
        }
    }
}

impl OpenList for BucketQueue {
    fn reset(&mut self, first_f: u32) {
        // 8 KB: cheaper than tracking which buckets were used.
        self.heads.fill(NONE);
        self.pool.clear();
        self.cursor = first_f / 2;
    }

    #[inline(always)]
    fn push(&mut self, f: u32, _h: u32, q: Queued) {
        // The clamp is a guard that a consistent heuristic never needs.
        let key = (f / 2).clamp(self.cursor, self.cursor + BUCKETS as u32 - 1);
        let b = key as usize % BUCKETS;
        let index = self.pool.len() as u32;
        self.pool.push((q, self.heads[b]));
        self.heads[b] = index;
    }

    #[inline(always)]
    fn pop(&mut self) -> Option<Queued> {
        // Every queued key lies within BUCKETS of the cursor: a full lap finds nothing only
        // when the queue is empty.
        for _ in 0..BUCKETS {
            let b = self.cursor as usize % BUCKETS;
            let head = self.heads[b];
            if head != NONE {
                let (q, next) = self.pool[head as usize];
                self.heads[b] = next;
                return Some(q);
            }
            self.cursor += 1;
        }
        None
    }
}

/// Reusable A* search state. One per planner; searches on maps of any size (buffers grow).
#[derive(Debug, Default)]
pub struct AStar {
    nodes: Nodes,
    heap: BinaryHeap<HeapEntry>,
    buckets: BucketQueue,
}

impl AStar {
    pub fn new() -> Self {
        AStar::default()
    }

    /// Cheapest path from `start` to `goal` (both walkable cells of `map`), written into `path`
    /// (cleared first) from start to goal.
    pub fn search(
        &mut self,
        map: &WeightMap,
        start: Cell,
        goal: Cell,
        heuristic: Heuristic,
        path: &mut Vec<Cell>,
    ) -> Result<SearchStats, Unreachable> {
        match heuristic {
            Heuristic::Manhattan => run(
                &mut self.nodes,
                map,
                start,
                goal,
                heuristic::manhattan,
                &mut self.heap,
                path,
            ),
            Heuristic::Euclidean => run(
                &mut self.nodes,
                map,
                start,
                goal,
                heuristic::euclidean,
                &mut self.heap,
                path,
            ),
            Heuristic::Chebyshev => run(
                &mut self.nodes,
                map,
                start,
                goal,
                heuristic::chebyshev,
                &mut self.buckets,
                path,
            ),
            Heuristic::Octile => run(
                &mut self.nodes,
                map,
                start,
                goal,
                heuristic::octile,
                &mut self.buckets,
                path,
            ),
        }
    }
}

/// Per-node search state, reused between searches.
#[derive(Debug, Default)]
struct Nodes {
    state: Vec<NodeState>,
    generation: u32,
}

impl Nodes {
    fn next_generation(&mut self, len: usize) -> (u32, u32) {
        if self.state.len() != len {
            self.state.clear();
            self.state.resize(len, NodeState::default());
            self.generation = 0;
        }
        if self.generation >= MAX_GENERATION {
            self.state.fill(NodeState::default());
            self.generation = 0;
        }
        self.generation += 1;
        (2 * self.generation, 2 * self.generation + 1)
    }
}

/// The search loop, one copy per heuristic and open list.
#[inline(always)]
fn run<H: Fn(u32, u32) -> u32, Q: OpenList>(
    this: &mut Nodes,
    map: &WeightMap,
    start: Cell,
    goal: Cell,
    h: H,
    open_list: &mut Q,
    path: &mut Vec<Cell>,
) -> Result<SearchStats, Unreachable> {
    path.clear();
    if !map.is_walkable(start) || !map.is_walkable(goal) {
        return Err(Unreachable { expanded: 0 });
    }
    let (open, closed) = this.next_generation(map.node_count());
    let s = map.index(start);
    let t = map.index(goal);
    let (gi, gj) = (goal.i, goal.j);
    let h0 = h(start.i.abs_diff(gi), start.j.abs_diff(gj));
    open_list.reset(h0);
    let nodes = &mut this.state[..];
    nodes[s] = NodeState {
        g: 0,
        tag: open << 3,
    };
    open_list.push(
        h0,
        h0,
        Queued {
            node: s as u32,
            i: start.i as u16,
            j: start.j as u16,
        },
    );
    let mut expanded = 0u32;
    while let Some(e) = open_list.pop() {
        let n = e.node as usize;
        let state = &mut nodes[n];
        if state.tag >> 3 == closed {
            continue;
        }
        state.tag = (closed << 3) | (state.tag & 7);
        if n == t {
            let cost = state.g as u64;
            let mut k = t;
            while k != s {
                path.push(map.cell(k));
                k = map.neighbour_back(k, (nodes[k].tag & 7) as usize);
            }
            path.push(start);
            path.reverse();
            return Ok(SearchStats {
                cost_tenths: cost,
                expanded,
            });
        }
        expanded += 1;
        let g = state.g;
        let (ni, nj) = (e.i as i32, e.j as i32);
        // A plain loop over the legal-move bits (a callback per move would not be inlined).
        let mut bits = map.legal_moves(n);
        while bits != 0 {
            let d = bits.trailing_zeros() as usize;
            bits &= bits - 1;
            let m = map.neighbour(n, d);
            let ng = g + map.move_cost(m, d);
            let ms = &mut nodes[m];
            if ms.tag >> 3 >= open && ng >= ms.g {
                continue;
            }
            *ms = NodeState {
                g: ng,
                tag: (open << 3) | d as u32,
            };
            let (di, dj) = DIRECTIONS[d];
            let (mi, mj) = ((ni + di) as u32, (nj + dj) as u32);
            let hm = h(mi.abs_diff(gi), mj.abs_diff(gj));
            open_list.push(
                ng + hm,
                hm,
                Queued {
                    node: m as u32,
                    i: mi as u16,
                    j: mj as u16,
                },
            );
        }
    }
    Err(Unreachable { expanded })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::planning::grid_spec::{GridBounds, GridSpec};
    use crate::planning::obstacle::Circle;

    fn map(w: u32, h: u32) -> WeightMap {
        let b = GridBounds {
            x_min_um: 0.0,
            y_min_um: 0.0,
            x_max_um: w as f64 * 10.0,
            y_max_um: h as f64 * 10.0,
        };
        WeightMap::new(GridSpec::new(b, w, h).unwrap(), 100)
    }

    #[test]
    fn free_grid_costs_octile() {
        let m = map(20, 10);
        let mut a = AStar::new();
        let mut p = Vec::new();
        for heuristic in Heuristic::ALL {
            let s = a
                .search(&m, Cell::new(0, 0), Cell::new(15, 6), heuristic, &mut p)
                .unwrap();
            if heuristic != Heuristic::Manhattan {
                assert_eq!(s.cost_tenths, 9 * 100 + 6 * 140, "{heuristic}");
            }
            assert_eq!(m.path_cost_tenths(&p), Some(s.cost_tenths));
            assert_eq!(p.first(), Some(&Cell::new(0, 0)));
            assert_eq!(p.last(), Some(&Cell::new(15, 6)));
        }
        let same = a.search(
            &m,
            Cell::new(3, 3),
            Cell::new(3, 3),
            Heuristic::Octile,
            &mut p,
        );
        assert_eq!(same.map(|s| s.cost_tenths), Ok(0));
        assert_eq!(p, vec![Cell::new(3, 3)]);
    }

    #[test]
    fn walled_off_goal_is_unreachable_not_a_hang() {
        let mut m = map(20, 20);
        // A closed square of one-cell walls (cells 11..=19) around cell (15, 15).
        let mut walls = Vec::new();
        for k in 0..9 {
            let a = 115.0 + k as f64 * 10.0;
            for (x, y) in [(a, 115.0), (a, 195.0), (115.0, a), (195.0, a)] {
                walls.push(Circle {
                    x_um: x,
                    y_um: y,
                    radius_um: 6.0,
                    boundary_um: 0.0,
                });
            }
        }
        m.rebuild(&walls);
        let mut a = AStar::new();
        let mut p = Vec::new();
        for heuristic in Heuristic::ALL {
            let r = a.search(&m, Cell::new(0, 0), Cell::new(15, 15), heuristic, &mut p);
            assert!(r.is_err(), "{r:?}");
            assert!(p.is_empty());
            // The state is reusable afterwards.
            assert!(a
                .search(&m, Cell::new(0, 0), Cell::new(5, 5), heuristic, &mut p)
                .is_ok());
        }
    }
}
