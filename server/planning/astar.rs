//! A* on the weight map's 8-connected graph (thesis Part II III-B, `PathPlanner::FindPath`).
//!
//! Built to replan every frame: all per-node state sits in one flat array of 8-byte words that is
//! reused between searches and never cleared (a generation stamp in the high bits tells this
//! search's nodes from stale ones, so a single compare decides whether a move improves a node).
//! A node whose cost drops is pushed again rather than moved; each open-list entry carries the
//! cost it was queued with, and an entry whose cost no longer matches its node's is skipped when
//! popped (so no closed flag is needed). The eight moves are written out per direction, each with
//! its offset and cost field fixed at compile time; the open list's hot fields live in a per-search
//! value so they stay in registers. The heuristic and the open list are type parameters, so each
//! combination gets its own monomorphised loop:
//!
//! - consistent heuristics (octile, Chebyshev): a **bucket queue** on the integer `f`. With
//!   consistent `h`, the `f` of every open node lies within one move cost plus one heuristic step
//!   of the smallest (at most 3710 + 140 tenths with weights up to 255), and all costs are even,
//!   so 2048 circular buckets of `f / 2` hold them all; push and pop are O(1). Within a bucket the
//!   newest node comes first, which favours nodes nearer the goal on ties.
//! - the others (Manhattan, Euclidean): a binary heap of 24-byte entries keyed `f << 18 | h` (ties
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

/// Eight bytes per node, packed so that one comparison decides a relaxation:
/// `age << 35 | g << 3 | direction from the parent`. The age is `MAX_GENERATION - generation`,
/// so the current search's nodes have the smallest age and any older (or never written,
/// `u64::MAX`) state compares above every candidate, as "g = infinity".
type NodeState = u64;

/// Never written in any search: larger than every stamped state.
const UNSEEN: NodeState = u64::MAX;

/// Generations before the ages wrap and the node array is cleared once (29 bits of age).
const MAX_GENERATION: u64 = (1 << 29) - 2;

/// The cost so far stored in a node's state.
#[inline(always)]
fn state_g(state: NodeState) -> u32 {
    (state >> 3) as u32
}

/// What the open list stores: the node, its cost when queued (an entry whose cost no longer
/// matches the node's is stale: a cheaper way was queued since) and its cell (so no division
/// per expansion).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct Queued {
    node: u32,
    g: u32,
    i: u16,
    j: u16,
}

/// The open list, behind the two implementations of the module doc. A search works on a view
/// handed out by `start`, a value of its own: its hot fields (pool slots, cursor) can then live in
/// registers; writes through a `&mut self` would make every push reload them from memory.
trait OpenList {
    type Search<'a>: OpenSearch
    where
        Self: 'a;
    /// Empty the list for a search whose start has `f = first_f`.
    fn start(&mut self, first_f: u32) -> Self::Search<'_>;
}

trait OpenSearch {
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
    type Search<'a> = &'a mut BinaryHeap<HeapEntry>;

    fn start(&mut self, _first_f: u32) -> Self::Search<'_> {
        self.clear();
        self
    }
}

impl OpenSearch for &mut BinaryHeap<HeapEntry> {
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
/// slots: a push writes the next free slot and relinks the bucket head, a pop unlinks it.
#[derive(Debug)]
struct BucketQueue {
    /// Index into `pool` of each bucket's newest entry, `NONE` when empty.
    heads: Box<[u32; BUCKETS]>,
    /// The slots, kept between searches (a search holds them in its [`BucketSearch`]).
    pool: Vec<Slot>,
}

/// An entry and the index of the next (older) entry of the same bucket.
type Slot = (Queued, u32);

const BUCKETS: usize = 2048;
const NONE: u32 = u32::MAX;
const FREE_SLOT: Slot = (
    Queued {
        node: 0,
        g: 0,
        i: 0,
        j: 0,
    },
    NONE,
);

impl Default for BucketQueue {
    fn default() -> Self {
        BucketQueue {
            heads: Box::new([NONE; BUCKETS]),
            pool: Vec::new(),
        }
    }
}

/// One search's view of a [`BucketQueue`]; gives the pool back when dropped.
struct BucketSearch<'a> {
    heads: &'a mut [u32; BUCKETS],
    home: &'a mut Vec<Slot>,
    /// Taken from `home` for the search; slots from `top` on are free.
    pool: Vec<Slot>,
    top: usize,
    /// Smallest `f / 2` that may still be queued.
    cursor: u32,
}

impl OpenList for BucketQueue {
    type Search<'a> = BucketSearch<'a>;

    fn start(&mut self, first_f: u32) -> BucketSearch<'_> {
        // 8 KB: cheaper than tracking which buckets were used.
        self.heads.fill(NONE);
        BucketSearch {
            heads: &mut self.heads,
            pool: std::mem::take(&mut self.pool),
            home: &mut self.pool,
            top: 0,
            cursor: first_f / 2,
        }
    }
}

impl Drop for BucketSearch<'_> {
    fn drop(&mut self) {
        *self.home = std::mem::take(&mut self.pool);
    }
}

/// The pool with room for more slots; by value, so the search's copy never has its address
/// taken (which would send every push through memory again).
#[cold]
#[inline(never)]
fn grown(mut pool: Vec<Slot>) -> Vec<Slot> {
    pool.resize(2 * pool.len() + 64, FREE_SLOT);
    pool
}

impl OpenSearch for BucketSearch<'_> {
    #[inline(always)]
    fn push(&mut self, f: u32, _h: u32, q: Queued) {
        // The clamp is a guard that a consistent heuristic never needs.
        let key = (f / 2).clamp(self.cursor, self.cursor + BUCKETS as u32 - 1);
        let b = key as usize % BUCKETS;
        if self.top == self.pool.len() {
            self.pool = grown(std::mem::take(&mut self.pool));
        }
        self.pool[self.top] = (q, self.heads[b]);
        self.heads[b] = self.top as u32;
        self.top += 1;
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
    generation: u64,
}

impl Nodes {
    /// Start a search on `len` nodes; returns its `age << 35` (see [`NodeState`]).
    fn next_generation(&mut self, len: usize) -> u64 {
        if self.state.len() != len {
            self.state.clear();
            self.state.resize(len, UNSEEN);
            self.generation = 0;
        }
        if self.generation >= MAX_GENERATION {
            self.state.fill(UNSEEN);
            self.generation = 0;
        }
        self.generation += 1;
        (MAX_GENERATION + 1 - self.generation) << 35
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
    let age = this.next_generation(map.node_count());
    let s = map.index(start);
    let t = map.index(goal);
    let (gi, gj) = (goal.i, goal.j);
    let stride = map.stride() as isize;
    let h0 = h(start.i.abs_diff(gi), start.j.abs_diff(gj));
    let mut open_list = open_list.start(h0);
    // As long as the map's arrays: one bounds check per move serves both.
    let nodes = &mut this.state[..map.node_count()];
    nodes[s] = age;
    open_list.push(
        h0,
        h0,
        Queued {
            node: s as u32,
            g: 0,
            i: start.i as u16,
            j: start.j as u16,
        },
    );
    let mut expanded = 0u32;
    while let Some(e) = open_list.pop() {
        let n = e.node as usize;
        if state_g(nodes[n]) != e.g {
            continue;
        }
        if n == t {
            let (mut k, mut c) = (t, goal);
            while k != s {
                path.push(c);
                let d = (nodes[k] & 7) as usize;
                let (di, dj) = DIRECTIONS[d];
                k = map.neighbour_back(k, d);
                c = Cell::new((c.i as i32 - di) as u32, (c.j as i32 - dj) as u32);
            }
            path.push(start);
            path.reverse();
            return Ok(SearchStats {
                cost_tenths: e.g as u64,
                expanded,
            });
        }
        expanded += 1;
        let bits = map.legal_moves(n);
        // Written out per direction (a macro, as a closure called eight times is not inlined)
        // so that each copy has its offset, cost field and step known at compile time.
        macro_rules! relax {
            ($d:literal) => {
                if bits & (1 << $d) != 0 {
                    let (di, dj) = DIRECTIONS[$d];
                    let m = (n as isize + di as isize + dj as isize * stride) as usize;
                    let ng = e.g + map.move_cost(m, $d);
                    let candidate = age | (ng as u64) << 3;
                    // Not seen in this search, or seen at a higher cost (`| 7`: a tie loses).
                    if candidate | 7 < nodes[m] {
                        nodes[m] = candidate | $d;
                        let (mi, mj) = ((e.i as i32 + di) as u32, (e.j as i32 + dj) as u32);
                        let hm = h(mi.abs_diff(gi), mj.abs_diff(gj));
                        let q = Queued {
                            node: m as u32,
                            g: ng,
                            i: mi as u16,
                            j: mj as u16,
                        };
                        open_list.push(ng + hm, hm, q);
                    }
                }
            };
        }
        relax!(0);
        relax!(1);
        relax!(2);
        relax!(3);
        relax!(4);
        relax!(5);
        relax!(6);
        relax!(7);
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
