//! The weight map of thesis Part II Algorithm 1 and the 8-connected graph A* searches on it.
//!
//! Algorithm 1 (Table I names): for every cell centre `G_p` and obstacle, `d = d(G_p, O_p)`;
//! `d <= O_r` makes the cell not walkable; `O_r < d <= O_r + O_b` gives the weight
//! `((O_r + O_b) - d) * G_w,max / O_b`; overlapping obstacles take the maximum; elsewhere 0.
//! Weights are rounded to whole numbers (0..=G_w,max, at most 255), so every cost is an integer.
//!
//! Moves (thesis III-B): to an orthogonal neighbour `10 + w(neighbour)`, to a diagonal one
//! `14 + 1.4 w(neighbour)`, a diagonal only when both orthogonal neighbours it passes are walkable
//! (no corner cutting). Costs are kept in **tenths** of these units: `100 + 10 w` and `140 + 14 w`,
//! exact integers. One more rule beyond the thesis makes every path provably collision-free: a
//! move whose straight segment between the two cell centres cuts into an obstacle (possible when
//! the obstacle is small next to a cell) is removed; those moves are found once per rebuild.
//!
//! Segments for line-of-sight smoothing and any-angle search are costed with the same rule
//! generalised: a segment from cell `a` to cell `b` visits the cells `p_1..p_K` of the digital line
//! (`K = max(|di|, |dj|)`), and costs `L(di, dj) / K * sum_k (100 + 10 w(p_k))` tenths, with the
//! length `L = sqrt(M^2 + 0.96 m^2)` (`M`, `m` the larger and smaller of `|di|`, `|dj|`). `L` is 1
//! for an orthogonal step and 1.4 for a diagonal one, so a one-step segment costs exactly its move;
//! it is a norm that never exceeds the octile length, so a straight line in free space never costs
//! more than the grid path it replaces. (Plain Euclidean length would not do: the thesis's 14 is
//! 10 sqrt 2 rounded down, so a pure diagonal would cost 1 % more as a line than as steps.)
//!
//! Data layout for per-frame replanning: flat arrays with a one-cell blocked border (no bounds
//! tests in the inner loop), the two move costs of each cell side by side in 4 bytes, a byte of
//! "cut move" bits per cell, all rebuilt in place without allocating.
//!
//! Pure: imports nothing from tokio, axum, serialport or wgpu.

use crate::geometry::RigPointUm;

use super::grid_spec::{Cell, GridSpec};
use super::obstacle::Circle;

/// Sentinel move cost of a cell that is not walkable.
const BLOCKED: u16 = u16::MAX;

/// Move costs into one cell [tenths]: orthogonal and diagonal.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct StepCost {
    orth: u16,
    diag: u16,
}

const FREE_STEP: StepCost = StepCost {
    orth: 100,
    diag: 140,
};
const BLOCKED_STEP: StepCost = StepCost {
    orth: BLOCKED,
    diag: BLOCKED,
};

/// The eight moves as (di, dj), in the order of the direction bits: four orthogonal, then four
/// diagonal.
pub const DIRECTIONS: [(i32, i32); 8] = [
    (1, 0),
    (-1, 0),
    (0, 1),
    (0, -1),
    (1, 1),
    (-1, 1),
    (1, -1),
    (-1, -1),
];

/// Largest `G_w,max` the map supports: weights are stored in a byte, and with it the costs of
/// any simple path on a 1024 x 768 grid still fit in 32 bits.
pub const MAX_WEIGHT_LIMIT: u8 = 255;

/// Length `L(di, dj) = sqrt(M^2 + 0.96 m^2)` in cells: 1 orthogonally, 1.4 diagonally (module doc).
pub fn segment_length_cells(di: i64, dj: i64) -> f64 {
    let (a, b) = (di.unsigned_abs() as f64, dj.unsigned_abs() as f64);
    let (big, small) = if a >= b { (a, b) } else { (b, a) };
    (big * big + 0.96 * small * small).sqrt()
}

/// The cells `p_0 = a, p_1, ..., p_K = b` of the digital line from `a` to `b`
/// (`p_k = a + round(k (b - a) / K)`, `K = max(|di|, |dj|)`); consecutive cells are 8-neighbours.
pub fn digital_line(a: Cell, b: Cell) -> impl Iterator<Item = Cell> {
    let di = b.i as i64 - a.i as i64;
    let dj = b.j as i64 - a.j as i64;
    let k_max = di.abs().max(dj.abs());
    let round_div = |num: i64, den: i64| -> i64 {
        // round(num / den) for den > 0, halves away from zero.
        let q = (2 * num.abs() + den) / (2 * den);
        if num < 0 {
            -q
        } else {
            q
        }
    };
    (0..=k_max).map(move |k| {
        if k_max == 0 {
            return a;
        }
        Cell {
            i: (a.i as i64 + round_div(k * di, k_max)) as u32,
            j: (a.j as i64 + round_div(k * dj, k_max)) as u32,
        }
    })
}

/// The weight map and move graph over one [`GridSpec`].
#[derive(Clone, Debug)]
pub struct WeightMap {
    grid: GridSpec,
    /// Row length of the padded arrays: width + 2.
    stride: usize,
    max_weight: u8,
    /// Weight of each cell (padded layout; 0 for blocked cells).
    weight: Vec<u8>,
    /// Move costs into each cell (padded layout; BLOCKED for walls and the border).
    step: Vec<StepCost>,
    /// Bit d set: the move in `DIRECTIONS[d]` out of this cell crosses an obstacle.
    cut: Vec<u8>,
    /// Bit d set: the move in `DIRECTIONS[d]` out of this cell is legal (precomputed per rebuild,
    /// so A* reads one byte per expansion).
    moves: Vec<u8>,
    /// `moves` of the grid without obstacles, copied in at each rebuild.
    free_moves: Vec<u8>,
    /// The obstacles the map was last built from.
    circles: Vec<Circle>,
    /// Index offset of each of the [`DIRECTIONS`] in the padded layout.
    offsets: [isize; 8],
}

impl WeightMap {
    /// An empty map (no obstacles) with `G_w,max = max_weight` (clamped to 1..=255).
    pub fn new(grid: GridSpec, max_weight: u8) -> Self {
        let stride = grid.width_cells() as usize + 2;
        let len = stride * (grid.height_cells() as usize + 2);
        let mut map = WeightMap {
            grid,
            stride,
            max_weight: max_weight.max(1),
            weight: vec![0; len],
            step: vec![BLOCKED_STEP; len],
            cut: vec![0; len],
            moves: vec![0; len],
            free_moves: Vec::new(),
            circles: Vec::new(),
            offsets: DIRECTIONS.map(|(di, dj)| di as isize + dj as isize * stride as isize),
        };
        map.rebuild(&[]);
        for n in 0..len {
            let (i, j) = (n % stride, n / stride);
            if (1..=grid.width_cells() as usize).contains(&i)
                && (1..=grid.height_cells() as usize).contains(&j)
            {
                map.moves[n] = map.compute_moves(n);
            }
        }
        map.free_moves = map.moves.clone();
        map
    }

    /// Rebuild the map in place for `circles` (thesis Algorithm 1, plus the cut moves).
    pub fn rebuild(&mut self, circles: &[Circle]) {
        self.circles.clear();
        self.circles.extend_from_slice(circles);
        let (w, h) = (
            self.grid.width_cells() as usize,
            self.grid.height_cells() as usize,
        );
        self.weight.fill(0);
        self.cut.fill(0);
        if self.free_moves.len() == self.moves.len() {
            self.moves.copy_from_slice(&self.free_moves);
        }
        for j in 0..h {
            let row = (j + 1) * self.stride + 1;
            self.step[row..row + w].fill(FREE_STEP);
        }
        let g_max = self.max_weight as f64;
        // Pass 1: walls and the maximum weight of the rings, and the move costs from them. A wall
        // wins over any weight, whichever obstacle comes first.
        for c in circles {
            let reach = c.radius_um + c.boundary_um;
            let Some((i0, i1, j0, j1)) = self.cells_within(c, reach) else {
                continue;
            };
            let (r2, reach2) = (c.radius_um * c.radius_um, reach * reach);
            for j in j0..=j1 {
                for i in i0..=i1 {
                    let cell = Cell::new(i, j);
                    let idx = self.index(cell);
                    let d2 = (self.grid.centre_um(cell) - c.centre_um()).norm_squared();
                    if d2 <= r2 {
                        self.step[idx] = BLOCKED_STEP;
                        self.weight[idx] = 0;
                    } else if c.boundary_um > 0.0 && d2 <= reach2 && self.step[idx].orth != BLOCKED
                    {
                        let wt = ((reach - d2.sqrt()) * g_max / c.boundary_um)
                            .round()
                            .clamp(0.0, g_max) as u8;
                        if wt > self.weight[idx] {
                            self.weight[idx] = wt;
                            let wt = wt as u16;
                            self.step[idx] = StepCost {
                                orth: 100 + 10 * wt,
                                diag: 140 + 14 * wt,
                            };
                        }
                    }
                }
            }
        }
        // Pass 2: moves between walkable centres whose segment still cuts an obstacle. Only cells
        // within one diagonal step of the rim can have one, and only moves towards the centre.
        let (dx, dy) = (self.grid.dx_um(), self.grid.dy_um());
        let step_um = dx.hypot(dy);
        for c in circles {
            let Some((i0, i1, j0, j1)) = self.cells_within(c, c.radius_um + step_um) else {
                continue;
            };
            let near2 = (c.radius_um + step_um).powi(2);
            for j in j0..=j1 {
                for i in i0..=i1 {
                    let cell = Cell::new(i, j);
                    let n = self.index(cell);
                    let a = self.grid.centre_um(cell);
                    let to_centre = c.centre_um() - a;
                    if self.step[n].orth == BLOCKED || to_centre.norm_squared() > near2 {
                        continue;
                    }
                    for (d, &(di, dj)) in DIRECTIONS.iter().enumerate() {
                        let v = RigPointUm::new(di as f64 * dx, dj as f64 * dy);
                        if v.dot(&to_centre) <= 0.0 {
                            continue;
                        }
                        let m = self.offset(n, di, dj);
                        if self.step[m].orth != BLOCKED && c.crosses_segment(a, a + v) {
                            self.cut[n] |= 1 << d;
                        }
                    }
                }
            }
        }
        // Pass 3: legal moves where walls or cuts changed them.
        for c in circles {
            let margin = 2.0 * self.grid.dx_um().max(self.grid.dy_um());
            let Some((i0, i1, j0, j1)) = self.cells_within(c, c.radius_um + margin) else {
                continue;
            };
            for j in j0..=j1 {
                for i in i0..=i1 {
                    let n = self.index(Cell::new(i, j));
                    self.moves[n] = self.compute_moves(n);
                }
            }
        }
    }

    /// Cells whose centres may lie within `reach` of the circle's centre, as inclusive
    /// (i0, i1, j0, j1), or `None` when the box misses the grid.
    fn cells_within(&self, c: &Circle, reach: f64) -> Option<(u32, u32, u32, u32)> {
        let b = self.grid.bounds();
        let span = |centre: f64, min: f64, step: f64, n: u32| -> Option<(u32, u32)> {
            let lo = ((centre - reach - min) / step - 0.5).floor();
            let hi = ((centre + reach - min) / step - 0.5).ceil();
            let last = n as f64 - 1.0;
            if !(lo.is_finite() && hi.is_finite()) || hi < 0.0 || lo > last {
                return None;
            }
            Some((lo.max(0.0) as u32, hi.min(last) as u32))
        };
        let (i0, i1) = span(
            c.x_um,
            b.x_min_um,
            self.grid.dx_um(),
            self.grid.width_cells(),
        )?;
        let (j0, j1) = span(
            c.y_um,
            b.y_min_um,
            self.grid.dy_um(),
            self.grid.height_cells(),
        )?;
        Some((i0, i1, j0, j1))
    }

    pub fn grid(&self) -> &GridSpec {
        &self.grid
    }

    /// `G_w,max`.
    pub fn max_weight(&self) -> u8 {
        self.max_weight
    }

    /// The obstacles the map was built from.
    pub fn circles(&self) -> &[Circle] {
        &self.circles
    }

    /// Length of the padded per-node arrays; node indices are below it.
    pub fn node_count(&self) -> usize {
        self.step.len()
    }

    /// Row length of the padded layout (width + 2).
    pub fn stride(&self) -> usize {
        self.stride
    }

    /// Node index of a cell (padded layout). The cell must be on the grid.
    #[inline]
    pub fn index(&self, cell: Cell) -> usize {
        (cell.j as usize + 1) * self.stride + cell.i as usize + 1
    }

    /// The cell of a node index returned by [`index`](Self::index) or a neighbour walk.
    #[inline]
    pub fn cell(&self, index: usize) -> Cell {
        Cell {
            i: (index % self.stride) as u32 - 1,
            j: (index / self.stride) as u32 - 1,
        }
    }

    #[inline]
    fn offset(&self, n: usize, di: i32, dj: i32) -> usize {
        (n as isize + di as isize + dj as isize * self.stride as isize) as usize
    }

    fn on_grid(&self, cell: Cell) -> bool {
        cell.i < self.grid.width_cells() && cell.j < self.grid.height_cells()
    }

    /// True when the cell is on the grid and its centre lies outside every obstacle.
    pub fn is_walkable(&self, cell: Cell) -> bool {
        self.on_grid(cell) && self.step[self.index(cell)].orth != BLOCKED
    }

    /// Algorithm 1's weight of a walkable cell, `None` for a wall or a cell off the grid.
    pub fn weight(&self, cell: Cell) -> Option<u8> {
        self.is_walkable(cell)
            .then(|| self.weight[self.index(cell)])
    }

    /// Bit `d` set: the move in `DIRECTIONS[d]` out of node `n` is legal (the target is
    /// walkable, a diagonal cuts no corner, the segment crosses no obstacle; none out of a
    /// wall). Precomputed: the one definition of the graph that A*, the any-angle search, the
    /// benchmark baseline and the test oracle all walk.
    #[inline(always)]
    pub fn legal_moves(&self, n: usize) -> u8 {
        self.moves[n]
    }

    /// What [`legal_moves`](Self::legal_moves) stores, from the move costs and the cut bits.
    fn compute_moves(&self, n: usize) -> u8 {
        if self.step[n].orth == BLOCKED {
            return 0;
        }
        let s = &self.step;
        let st = self.stride;
        let free = |k: usize| (s[k].orth != BLOCKED) as u8;
        let diag_free = |k: usize| (s[k].diag != BLOCKED) as u8;
        let (fe, fw, fnn, fs) = (free(n + 1), free(n - 1), free(n + st), free(n - st));
        let orth = fe | (fw << 1) | (fnn << 2) | (fs << 3);
        let diag = (fe & fnn & diag_free(n + st + 1)) << 4
            | (fw & fnn & diag_free(n + st - 1)) << 5
            | (fe & fs & diag_free(n - st + 1)) << 6
            | (fw & fs & diag_free(n - st - 1)) << 7;
        (orth | diag) & !self.cut[n]
    }

    /// Node index of the neighbour of `n` in direction `d` (an index into [`DIRECTIONS`]).
    #[inline(always)]
    pub fn neighbour(&self, n: usize, d: usize) -> usize {
        (n as isize + self.offsets[d]) as usize
    }

    /// Node index of the cell that reaches `m` by a move in direction `d` (the inverse of
    /// [`neighbour`](Self::neighbour)).
    #[inline(always)]
    pub fn neighbour_back(&self, m: usize, d: usize) -> usize {
        (m as isize - self.offsets[d]) as usize
    }

    /// Cost in tenths of the move into node `m` in direction `d` (orthogonal for `d < 4`).
    #[inline(always)]
    pub fn move_cost(&self, m: usize, d: usize) -> u32 {
        // Branch-free: directions 0..4 are orthogonal, 4..8 diagonal.
        let c = self.step[m];
        let packed = c.orth as u32 | (c.diag as u32) << 16;
        (packed >> ((d >> 2) << 4)) & 0xffff
    }

    /// Every legal move out of node `n`: `f(neighbour index, cost in tenths, direction)`.
    #[inline(always)]
    pub fn for_each_neighbour(&self, n: usize, mut f: impl FnMut(usize, u32, usize)) {
        let mut bits = self.legal_moves(n);
        while bits != 0 {
            let d = bits.trailing_zeros() as usize;
            bits &= bits - 1;
            let m = self.neighbour(n, d);
            f(m, self.move_cost(m, d), d);
        }
    }

    /// The legal moves out of node `n` as (neighbour index, cost in tenths), without allocating.
    pub fn neighbours(&self, n: usize) -> Neighbours {
        let mut out = Neighbours {
            items: [(0, 0); 8],
            len: 0,
            next: 0,
        };
        self.for_each_neighbour(n, |m, c, _| {
            out.items[out.len] = (m, c);
            out.len += 1;
        });
        out
    }

    /// Cost of the move `from -> to` in tenths, `None` when it is not a legal move.
    pub fn edge_cost(&self, from: Cell, to: Cell) -> Option<u32> {
        if !self.is_walkable(from) || !self.is_walkable(to) {
            return None;
        }
        let target = self.index(to);
        let mut found = None;
        self.for_each_neighbour(self.index(from), |m, c, _| {
            if m == target {
                found = Some(c);
            }
        });
        found
    }

    /// Cost in tenths of a path of moves, `None` when a step is not a legal move.
    pub fn path_cost_tenths(&self, cells: &[Cell]) -> Option<u64> {
        cells
            .windows(2)
            .map(|w| self.edge_cost(w[0], w[1]).map(u64::from))
            .sum()
    }

    /// True when the straight segment between the centres of `a` and `b` can be followed: every
    /// cell of its digital line is walkable and the segment cuts into no obstacle.
    pub fn line_clear(&self, a: Cell, b: Cell) -> bool {
        if !digital_line(a, b).all(|c| self.is_walkable(c)) {
            return false;
        }
        let (pa, pb) = (self.grid.centre_um(a), self.grid.centre_um(b));
        !self.circles.iter().any(|c| c.crosses_segment(pa, pb))
    }

    /// Cost of the straight segment `a -> b` in tenths (module doc); a one-step segment costs
    /// exactly its move. Assumes [`line_clear`](Self::line_clear).
    pub fn segment_cost(&self, a: Cell, b: Cell) -> f64 {
        let di = b.i as i64 - a.i as i64;
        let dj = b.j as i64 - a.j as i64;
        let k = di.abs().max(dj.abs());
        if k == 0 {
            return 0.0;
        }
        let wsum: u64 = digital_line(a, b)
            .skip(1)
            .map(|c| 100 + 10 * self.weight[self.index(c)] as u64)
            .sum();
        if k == 1 {
            return if di != 0 && dj != 0 {
                (wsum * 14 / 10) as f64
            } else {
                wsum as f64
            };
        }
        segment_length_cells(di, dj) / k as f64 * wsum as f64
    }

    /// Cost in tenths of a polyline through cell centres, the sum of its segment costs.
    pub fn polyline_cost(&self, cells: &[Cell]) -> f64 {
        cells
            .windows(2)
            .map(|w| self.segment_cost(w[0], w[1]))
            .sum()
    }

    /// True when every segment of the polyline is [`line_clear`](Self::line_clear).
    pub fn polyline_clear(&self, cells: &[Cell]) -> bool {
        cells.windows(2).all(|w| self.line_clear(w[0], w[1]))
    }

    /// The walkable cell whose centre is nearest to `p` (for a start inside an obstacle), or
    /// `None` when no cell is walkable. Searches square rings outwards from `p`'s cell.
    pub fn nearest_walkable(&self, from: Cell, p: RigPointUm) -> Option<Cell> {
        let (w, h) = (
            self.grid.width_cells() as i64,
            self.grid.height_cells() as i64,
        );
        let cell_min = self.grid.dx_um().min(self.grid.dy_um());
        let mut best: Option<(f64, Cell)> = None;
        for r in 0..w.max(h) {
            if let Some((d2, _)) = best {
                // Every cell of ring r is at least (r - 1) cells from p.
                let near = (r - 1) as f64 * cell_min;
                if near > 0.0 && near * near > d2 {
                    break;
                }
            }
            let (ci, cj) = (from.i as i64, from.j as i64);
            for j in (cj - r).max(0)..=(cj + r).min(h - 1) {
                for i in (ci - r).max(0)..=(ci + r).min(w - 1) {
                    if (i - ci).abs() != r && (j - cj).abs() != r {
                        continue;
                    }
                    let cell = Cell::new(i as u32, j as u32);
                    if !self.is_walkable(cell) {
                        continue;
                    }
                    let d2 = (self.grid.centre_um(cell) - p).norm_squared();
                    if best.is_none_or(|(b, _)| d2 < b) {
                        best = Some((d2, cell));
                    }
                }
            }
        }
        best.map(|(_, c)| c)
    }
}

/// Iterator over the legal moves out of one node: (neighbour index, cost in tenths).
#[derive(Clone, Debug)]
pub struct Neighbours {
    items: [(usize, u32); 8],
    len: usize,
    next: usize,
}

impl Iterator for Neighbours {
    type Item = (usize, u32);

    #[inline]
    fn next(&mut self) -> Option<Self::Item> {
        if self.next < self.len {
            self.next += 1;
            Some(self.items[self.next - 1])
        } else {
            None
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::planning::grid_spec::GridBounds;

    fn grid(w: u32, h: u32) -> GridSpec {
        let b = GridBounds {
            x_min_um: 0.0,
            y_min_um: 0.0,
            x_max_um: w as f64 * 10.0,
            y_max_um: h as f64 * 10.0,
        };
        GridSpec::new(b, w, h).unwrap()
    }

    fn circle(x: f64, y: f64, r: f64, b: f64) -> Circle {
        Circle {
            x_um: x,
            y_um: y,
            radius_um: r,
            boundary_um: b,
        }
    }

    #[test]
    fn algorithm_1_weights() {
        // Cells of 10 um; obstacle at the centre of cell (5, 5) = (55, 55) um, r 12, b 20.
        let mut m = WeightMap::new(grid(12, 12), 100);
        m.rebuild(&[circle(55.0, 55.0, 12.0, 20.0)]);
        assert!(!m.is_walkable(Cell::new(5, 5)));
        assert!(!m.is_walkable(Cell::new(6, 5)), "d = 10 <= 12");
        // (7, 5): d = 20, weight (32 - 20) * 100 / 20 = 60.
        assert_eq!(m.weight(Cell::new(7, 5)), Some(60));
        // (8, 5): d = 30 -> 10.
        assert_eq!(m.weight(Cell::new(8, 5)), Some(10));
        assert_eq!(m.weight(Cell::new(9, 5)), Some(0));
        // The overlap takes the maximum.
        m.rebuild(&[
            circle(55.0, 55.0, 12.0, 20.0),
            circle(95.0, 55.0, 5.0, 20.0),
        ]);
        // (8, 5) is 10 um from the second: (25 - 10) * 100 / 20 = 75 beats the first obstacle's 10.
        assert_eq!(m.weight(Cell::new(8, 5)), Some(75));
    }

    #[test]
    fn move_costs_and_corner_cutting() {
        let mut m = WeightMap::new(grid(6, 6), 100);
        assert_eq!(m.edge_cost(Cell::new(2, 2), Cell::new(3, 2)), Some(100));
        assert_eq!(m.edge_cost(Cell::new(2, 2), Cell::new(3, 3)), Some(140));
        assert_eq!(m.edge_cost(Cell::new(0, 0), Cell::new(0, 0)), None);
        // A tiny wall on cell (3, 2): the diagonal (2, 2) -> (3, 3) would cut its corner.
        m.rebuild(&[circle(35.0, 25.0, 1.0, 0.0)]);
        assert_eq!(m.edge_cost(Cell::new(2, 2), Cell::new(3, 3)), None);
        assert_eq!(m.edge_cost(Cell::new(2, 2), Cell::new(2, 3)), Some(100));
        assert_eq!(m.neighbours(m.index(Cell::new(0, 0))).count(), 3);
    }

    #[test]
    fn moves_through_a_small_obstacle_between_centres_are_cut() {
        // r = 4.9 at the midpoint of (2,2)-(3,2): both centres are 5 um away, outside it.
        let mut m = WeightMap::new(grid(6, 6), 100);
        m.rebuild(&[circle(30.0, 25.0, 4.9, 0.0)]);
        assert!(m.is_walkable(Cell::new(2, 2)) && m.is_walkable(Cell::new(3, 2)));
        assert_eq!(m.edge_cost(Cell::new(2, 2), Cell::new(3, 2)), None);
        assert_eq!(m.edge_cost(Cell::new(3, 2), Cell::new(2, 2)), None);
    }

    #[test]
    fn segment_cost_matches_moves_and_never_exceeds_octile() {
        let m = WeightMap::new(grid(20, 20), 100);
        assert_eq!(m.segment_cost(Cell::new(1, 1), Cell::new(2, 2)), 140.0);
        assert_eq!(m.segment_cost(Cell::new(1, 1), Cell::new(1, 2)), 100.0);
        assert!((m.segment_cost(Cell::new(0, 0), Cell::new(5, 5)) - 700.0).abs() < 1e-9);
        let c = m.segment_cost(Cell::new(0, 0), Cell::new(5, 3));
        assert!((c - 580.0).abs() < 1e-9 && c < 620.0, "{c}");
        let line: Vec<Cell> = digital_line(Cell::new(0, 0), Cell::new(5, 3)).collect();
        assert_eq!(line.len(), 6);
        assert!(line.windows(2).all(|w| w[0].is_neighbour_of(w[1])));
    }
}
