//! The time objective (issue 14 item 3): plan for the shortest *travel time*, not the shortest
//! path. The speed a bead can reach depends on where it is and which way it goes (the
//! force-authority map: 402-431 um/s at the centre, about 330-510 um/s at (-900, -600) um), so a
//! longer path through stronger field can be quicker.
//!
//! The time of a straight segment is what the path follower will take on it
//! (`control::path_follower`, speed schedule of `authority::speed_schedule`): its length over the
//! segment's cruise speed, `min(cruise, margin * slowest reachable speed along the segment in its
//! direction)`, the slowest sampled every [`SAMPLE_STEP_UM`] with both ends. One definition serves
//! the A* moves (one-cell segments), the smoothing (longer segments) and `predicted_time_s`, so
//! the search, the smoothing and the prediction all cost a path alike.
//!
//! Clearance from obstacles is kept as in the distance objective: a move into a cell of weight
//! `w` (thesis Algorithm 1) costs `1 + w / 10` times its time, as its length costs
//! `(100 + 10 w) / 100` times more there. `predicted_time_s` is the time alone.
//!
//! Pure: imports nothing from tokio, axum, serialport or wgpu.

use std::sync::Arc;

use nalgebra::Vector2;
use serde::{Deserialize, Serialize};

use crate::geometry::RigPointUm;

use super::grid_spec::{Cell, GridSpec};
use super::weight_map::{segment_length_cells, WeightMap, DIRECTIONS};

/// Spacing of the speed samples along a segment [um]; the speed schedule samples alike.
pub const SAMPLE_STEP_UM: f64 = 25.0;

/// What a plan minimises.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum Objective {
    /// Path length with the clearance weights (thesis Part II III-B).
    #[default]
    Distance,
    /// Travel time at the speed the coils can give in each place and direction.
    Time,
}

impl Objective {
    pub const ALL: [Objective; 2] = [Objective::Distance, Objective::Time];

    pub fn name(self) -> &'static str {
        match self {
            Objective::Distance => "distance",
            Objective::Time => "time",
        }
    }
}

impl std::fmt::Display for Objective {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for Objective {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Objective::ALL
            .into_iter()
            .find(|o| o.name() == s)
            .ok_or_else(|| format!("unknown objective `{s}`: expected distance or time"))
    }
}

/// Where the reachable speeds come from: the force-authority map (`authority::AuthorityMap`), or
/// anything else that knows the largest speed at a point in a direction.
pub trait SpeedField: Send + Sync + std::fmt::Debug {
    /// The largest speed [um/s] reachable at `p_um` exactly along `direction`; `None` outside
    /// the field's extent.
    fn speed_along(&self, p_um: RigPointUm, direction: Vector2<f64>) -> Option<f64>;

    /// The slowest of [`speed_along`](Self::speed_along) along the segment `from -> to` in its
    /// direction, sampled every `step_um` (both ends included); `None` when no sample lies in
    /// the field.
    fn slowest_along(&self, from: RigPointUm, to: RigPointUm, step_um: f64) -> Option<f64> {
        let d = to - from;
        let step = if step_um > 0.0 {
            step_um
        } else {
            SAMPLE_STEP_UM
        };
        let n = (d.norm() / step).ceil().max(1.0) as usize;
        (0..=n)
            .filter_map(|s| self.speed_along(from + d * (s as f64 / n as f64), d))
            .reduce(f64::min)
    }
}

/// The follower's speeds, for costing a path in time.
#[derive(Clone, Debug)]
pub struct TimeModel {
    pub field: Arc<dyn SpeedField>,
    /// The follower's cruise speed [um/s] (`control.follower.cruise_um_s`).
    pub cruise_um_s: f64,
    /// The fraction of the reachable speed the follower asks for (`control.follower.speed_margin`).
    pub margin: f64,
}

impl TimeModel {
    /// The speed [um/s] the follower cruises at on the segment `from -> to`: the cruise speed,
    /// capped by the margin times the slowest reachable speed along it.
    pub fn segment_speed_um_s(&self, from: RigPointUm, to: RigPointUm) -> f64 {
        let cap = self
            .field
            .slowest_along(from, to, SAMPLE_STEP_UM)
            .map_or(f64::INFINITY, |v| v * self.margin);
        self.cruise_um_s.min(cap)
    }

    /// Time [s] to follow the segment `from -> to`.
    pub fn segment_time_s(&self, from: RigPointUm, to: RigPointUm) -> f64 {
        let len = (to - from).norm();
        if len == 0.0 {
            return 0.0;
        }
        len / self.segment_speed_um_s(from, to)
    }

    /// Time [s] to follow a polyline at its cruise speeds (no acceleration, corners at speed):
    /// the plan's `predicted_time_s`.
    pub fn polyline_time_s(&self, points: &[RigPointUm]) -> f64 {
        points
            .windows(2)
            .map(|w| self.segment_time_s(w[0], w[1]))
            .sum()
    }
}

/// The time model laid on one planning grid: the cruise speed of every move out of every cell
/// (the eight [`DIRECTIONS`]), so the search reads a table.
#[derive(Clone, Debug)]
pub struct MoveSpeeds {
    width: u32,
    /// [um/s], `[(j * width + i) * 8 + d]`; 0 for a move off the grid.
    speeds: Vec<f64>,
    /// Length of a move in each direction [um].
    lengths_um: [f64; 8],
    /// The fastest move anywhere [um/s]: the heuristic's speed.
    fastest_um_s: f64,
    /// Cell size [um].
    cell_um: (f64, f64),
}

impl MoveSpeeds {
    /// The move speeds of `model` on `grid`.
    pub fn new(model: &TimeModel, grid: &GridSpec) -> MoveSpeeds {
        let (w, h) = (grid.width_cells(), grid.height_cells());
        let mut speeds = Vec::with_capacity((w * h) as usize * 8);
        for j in 0..h {
            for i in 0..w {
                let from = grid.centre_um(Cell::new(i, j));
                for (di, dj) in DIRECTIONS {
                    let (ti, tj) = (i as i64 + di as i64, j as i64 + dj as i64);
                    let on_grid = ti >= 0 && tj >= 0 && ti < w as i64 && tj < h as i64;
                    speeds.push(if on_grid {
                        let to = grid.centre_um(Cell::new(ti as u32, tj as u32));
                        model.segment_speed_um_s(from, to)
                    } else {
                        0.0
                    });
                }
            }
        }
        let (cw, ch) = (grid.dx_um(), grid.dy_um());
        let lengths_um = DIRECTIONS.map(|(di, dj)| (di as f64 * cw).hypot(dj as f64 * ch));
        let fastest_um_s = speeds.iter().copied().fold(0.0, f64::max);
        MoveSpeeds {
            width: w,
            speeds,
            lengths_um,
            fastest_um_s,
            cell_um: (cw, ch),
        }
    }

    /// Cruise speed of the move out of `cell` in direction `d` [um/s].
    #[inline]
    pub fn speed(&self, cell: Cell, d: usize) -> f64 {
        self.speeds[(cell.j * self.width + cell.i) as usize * 8 + d]
    }

    /// Time [s] of the move out of `cell` in direction `d`, without weights.
    #[inline]
    pub fn move_time_s(&self, cell: Cell, d: usize) -> f64 {
        self.lengths_um[d] / self.speed(cell, d)
    }

    /// The fastest move anywhere [um/s].
    pub fn fastest_um_s(&self) -> f64 {
        self.fastest_um_s
    }

    /// A lower bound [s] on the time from a cell to one `di`, `dj` cells away: the shortest
    /// 8-connected path (`min(di, dj)` diagonals, the rest straight) at the fastest speed.
    /// Admissible and consistent, as every move takes at least its length over that speed.
    #[inline]
    pub fn lower_bound_s(&self, di: u32, dj: u32) -> f64 {
        let (cw, ch) = self.cell_um;
        let m = di.min(dj) as f64;
        let len = m * cw.hypot(ch) + (di as f64 - m) * cw + (dj as f64 - m) * ch;
        len / self.fastest_um_s
    }
}

/// The time-objective cost of the straight segment `a -> b` (assumed clear): its follower time
/// times the mean clearance factor `1 + w / 10` of the cells it enters (the same factor the
/// weight map's [`WeightMap::segment_cost`] puts on length). A one-cell segment costs exactly its
/// A* move.
pub fn segment_time_cost(map: &WeightMap, model: &TimeModel, a: Cell, b: Cell) -> f64 {
    let di = b.i as i64 - a.i as i64;
    let dj = b.j as i64 - a.j as i64;
    if di == 0 && dj == 0 {
        return 0.0;
    }
    let grid = map.grid();
    let factor = map.segment_cost(a, b) / (100.0 * segment_length_cells(di, dj));
    model.segment_time_s(grid.centre_um(a), grid.centre_um(b)) * factor
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::planning::grid_spec::GridBounds;

    /// Speed grows with x: 100 um/s at x = 0, 200 at x = 1000, whatever the direction.
    #[derive(Debug)]
    struct Ramp;

    impl SpeedField for Ramp {
        fn speed_along(&self, p: RigPointUm, _d: Vector2<f64>) -> Option<f64> {
            (0.0..=1000.0).contains(&p.x).then(|| 100.0 + p.x * 0.1)
        }
    }

    fn model() -> TimeModel {
        TimeModel {
            field: Arc::new(Ramp),
            cruise_um_s: 1e4,
            margin: 0.5,
        }
    }

    #[test]
    fn a_segment_moves_at_the_margin_of_its_slowest_sample() {
        let m = model();
        let (a, b) = (Vector2::new(100.0, 0.0), Vector2::new(500.0, 0.0));
        // Slowest at x = 100: 110 um/s, half of it.
        assert!((m.segment_speed_um_s(a, b) - 55.0).abs() < 1e-9);
        assert!((m.segment_time_s(a, b) - 400.0 / 55.0).abs() < 1e-9);
        // The cruise speed caps it.
        let slow = TimeModel {
            cruise_um_s: 20.0,
            ..m.clone()
        };
        assert!((slow.segment_time_s(a, b) - 20.0).abs() < 1e-9);
        // Outside the field: the cruise speed alone.
        let out = Vector2::new(-500.0, 0.0);
        assert_eq!(m.segment_speed_um_s(out, out - Vector2::new(1.0, 0.0)), 1e4);
    }

    #[test]
    fn the_lower_bound_never_exceeds_a_move() {
        let grid = GridSpec::new(
            GridBounds {
                x_min_um: 0.0,
                y_min_um: 0.0,
                x_max_um: 1000.0,
                y_max_um: 600.0,
            },
            20,
            10,
        )
        .unwrap();
        let s = MoveSpeeds::new(&model(), &grid);
        for j in 1..9 {
            for i in 1..19 {
                for (d, (di, dj)) in DIRECTIONS.iter().enumerate() {
                    let t = s.move_time_s(Cell::new(i, j), d);
                    let h = s.lower_bound_s(di.unsigned_abs(), dj.unsigned_abs());
                    assert!(h <= t + 1e-12, "{i},{j} d{d}: {h} > {t}");
                }
            }
        }
        assert_eq!("time".parse::<Objective>(), Ok(Objective::Time));
        assert!("fast"
            .parse::<Objective>()
            .unwrap_err()
            .contains("distance"));
    }
}
