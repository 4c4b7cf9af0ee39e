//! Path smoothing: thesis Part II Algorithm 2 ("Path Smoothening", `PathPlanner::PostSmooth`),
//! and the choice between it, no smoothing and the any-angle search.
//!
//! Algorithm 2 walks the A* node list keeping an anchor `N` (first the start). For each node `i`
//! it compares the cost of the straight line `N -> node_i` with the cost of the A* path between
//! them; when the line is dearer (or not clear of obstacles), node `i - 1` joins the smoothed list
//! and becomes the new anchor. Two corrections to the printed algorithm: the comparison is with
//! the A* cost *between* `N` and node `i` (`g_i - g_N`; the printed `cost(NodeList[i])` is the
//! cost from the start, which would accept lines dearer than what they replace), and the goal is
//! appended at the end (the printed loop never adds it). Each accepted line costs no more than the
//! A* stretch it replaces and is clear, so the smoothed path is never costlier than the A* path
//! and never crosses an obstacle.
//!
//! Pure: imports nothing from tokio, axum, serialport or wgpu.

use serde::{Deserialize, Serialize};

use super::grid_spec::Cell;
use super::weight_map::WeightMap;

/// How the A* path is turned into waypoints.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, utoipa::ToSchema)]
pub enum Smoothing {
    /// Every cell of the A* path.
    #[serde(rename = "none")]
    None,
    /// Thesis Algorithm 2 on the A* path.
    #[default]
    #[serde(rename = "los")]
    LineOfSight,
    /// Theta*-style any-angle search instead of A* (shorter, slower).
    #[serde(rename = "any-angle")]
    AnyAngle,
}

impl Smoothing {
    pub const ALL: [Smoothing; 3] = [Smoothing::None, Smoothing::LineOfSight, Smoothing::AnyAngle];

    pub fn name(self) -> &'static str {
        match self {
            Smoothing::None => "none",
            Smoothing::LineOfSight => "los",
            Smoothing::AnyAngle => "any-angle",
        }
    }
}

impl std::fmt::Display for Smoothing {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for Smoothing {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Smoothing::ALL
            .into_iter()
            .find(|m| m.name() == s)
            .ok_or_else(|| format!("unknown smoothing `{s}`: expected none, los or any-angle"))
    }
}

/// Thesis Algorithm 2 (with the two corrections of the module doc) on a path through cell
/// centres: an A* path of moves, or the waypoints of the any-angle search (whose collinear
/// corners it removes). Writes the kept nodes (first and last included) into `out`.
pub fn smooth_line_of_sight(map: &WeightMap, path: &[Cell], out: &mut Vec<Cell>) {
    smooth_keeping(map, path, out, |a, b| map.segment_cost(a, b));
}

/// Algorithm 2 for any segment cost `cost(a, b)` (a clear straight segment; a one-cell segment
/// must cost its move, as [`WeightMap::segment_cost`] and the time objective's
/// `segment_time_cost` do): a line replaces a stretch only when it costs no more, so the smoothed
/// path never costs more than the path, under the objective the path was searched for.
pub fn smooth_keeping(
    map: &WeightMap,
    path: &[Cell],
    out: &mut Vec<Cell>,
    cost: impl Fn(Cell, Cell) -> f64,
) {
    out.clear();
    if path.len() <= 2 {
        out.extend_from_slice(path);
        return;
    }
    // g[i]: cost from path[0] to path[i] along the path.
    let mut g = Vec::with_capacity(path.len());
    let mut acc = 0.0;
    g.push(0.0);
    for w in path.windows(2) {
        acc += cost(w[0], w[1]);
        g.push(acc);
    }
    out.push(path[0]);
    let mut anchor = 0usize;
    for i in 2..path.len() {
        let stretch = g[i] - g[anchor];
        let accept =
            map.line_clear(path[anchor], path[i]) && cost(path[anchor], path[i]) <= stretch + 1e-9;
        if !accept {
            anchor = i - 1;
            out.push(path[anchor]);
        }
    }
    out.push(path[path.len() - 1]);
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::planning::astar::AStar;
    use crate::planning::grid_spec::{GridBounds, GridSpec};
    use crate::planning::heuristic::Heuristic;
    use crate::planning::obstacle::Circle;

    #[test]
    fn a_free_staircase_becomes_one_line() {
        let b = GridBounds {
            x_min_um: 0.0,
            y_min_um: 0.0,
            x_max_um: 300.0,
            y_max_um: 200.0,
        };
        let mut m = WeightMap::new(GridSpec::new(b, 30, 20).unwrap(), 100);
        let mut a = AStar::new();
        let (mut p, mut s) = (Vec::new(), Vec::new());
        a.search(
            &m,
            Cell::new(1, 1),
            Cell::new(25, 12),
            Heuristic::Octile,
            &mut p,
        )
        .unwrap();
        smooth_line_of_sight(&m, &p, &mut s);
        assert_eq!(s, vec![Cell::new(1, 1), Cell::new(25, 12)]);
        // Around an obstacle: a few corners, cheaper, clear.
        m.rebuild(&[Circle {
            x_um: 130.0,
            y_um: 70.0,
            radius_um: 40.0,
            boundary_um: 20.0,
        }]);
        let st = a
            .search(
                &m,
                Cell::new(1, 1),
                Cell::new(25, 12),
                Heuristic::Octile,
                &mut p,
            )
            .unwrap();
        smooth_line_of_sight(&m, &p, &mut s);
        assert!(s.len() >= 3 && s.len() < p.len() / 2, "{s:?}");
        assert!(m.polyline_clear(&s));
        assert!(m.polyline_cost(&s) <= st.cost_tenths as f64 + 1e-9);
    }
}
