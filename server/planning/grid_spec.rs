//! The planning grid: a rectangle of the rig frame (normally the camera's field of view) cut into
//! `width_cells x height_cells` equal cells. Cell `(i, j)` has its centre at
//! `x = x_min + (i + 0.5) dx`, `y = y_min + (j + 0.5) dy` (issue 5; thesis Part II III-B maps
//! "the screen" onto a 64 x 48 grid).
//!
//! Pure: imports nothing from tokio, axum, serialport or wgpu.

use crate::geometry::CameraConfig;
use crate::geometry::RigPointUm;

use super::plan_error::PlanError;

/// An axis-aligned rectangle of the rig frame [um].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GridBounds {
    pub x_min_um: f64,
    pub y_min_um: f64,
    pub x_max_um: f64,
    pub y_max_um: f64,
}

impl GridBounds {
    /// The nominal camera field of view, centred on the rig origin:
    /// `width_px * nominal_um_per_px` by `height_px * nominal_um_per_px` (1024 x 768 px at
    /// 2.34 um/px gives 2396 x 1797 um). Pass a calibrated view instead when there is one.
    pub fn camera_view(camera: &CameraConfig) -> Self {
        let hw = camera.width_px as f64 * camera.nominal_um_per_px * 0.5;
        let hh = camera.height_px as f64 * camera.nominal_um_per_px * 0.5;
        GridBounds {
            x_min_um: -hw,
            y_min_um: -hh,
            x_max_um: hw,
            y_max_um: hh,
        }
    }

    /// True when `p` lies in the closed rectangle.
    pub fn contains(&self, p: RigPointUm) -> bool {
        (self.x_min_um..=self.x_max_um).contains(&p.x)
            && (self.y_min_um..=self.y_max_um).contains(&p.y)
    }
}

/// One grid cell by column `i` (along x) and row `j` (along y, upwards).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct Cell {
    pub i: u32,
    pub j: u32,
}

impl Cell {
    pub fn new(i: u32, j: u32) -> Self {
        Cell { i, j }
    }

    /// True when the two cells are distinct 8-neighbours.
    pub fn is_neighbour_of(&self, other: Cell) -> bool {
        let di = self.i.abs_diff(other.i);
        let dj = self.j.abs_diff(other.j);
        di <= 1 && dj <= 1 && di + dj > 0
    }
}

/// Why a text is not a grid size in cells.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("`{0}` is not W,H (or WxH) in whole cells")]
pub struct CellsSyntaxError(pub String);

/// The one parser of a grid size in cells: `W,H` or `WxH` (`X` too; spaces around the numbers
/// allowed), two whole numbers. Used by `microsteer plan --grid`, `microsteer authority --grid`
/// and `GET /api/v1/fieldmap?grid=`; each checks the range it allows ([`GridSpec::new`], or the
/// field map's display grid).
pub fn parse_cells(text: &str) -> Result<(u32, u32), CellsSyntaxError> {
    text.split_once([',', 'x', 'X'])
        .and_then(|(w, h)| Some((w.trim().parse::<u32>().ok()?, h.trim().parse::<u32>().ok()?)))
        .ok_or_else(|| CellsSyntaxError(text.to_string()))
}

/// The grid: bounds and cell counts.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GridSpec {
    bounds: GridBounds,
    width_cells: u32,
    height_cells: u32,
    dx_um: f64,
    dy_um: f64,
}

impl GridSpec {
    /// Fewest cells along a side: a grid needs two to have a neighbour.
    pub const MIN_SIDE_CELLS: u32 = 2;
    /// Widest grid supported: the camera's full 1024 px.
    pub const MAX_WIDTH_CELLS: u32 = 1024;
    /// Tallest grid supported: the camera's full 768 px.
    pub const MAX_HEIGHT_CELLS: u32 = 768;

    /// A grid of `width_cells x height_cells` over `bounds`; 2 x 2 up to 1024 x 768 cells.
    pub fn new(bounds: GridBounds, width_cells: u32, height_cells: u32) -> Result<Self, PlanError> {
        if !(Self::MIN_SIDE_CELLS..=Self::MAX_WIDTH_CELLS).contains(&width_cells)
            || !(Self::MIN_SIDE_CELLS..=Self::MAX_HEIGHT_CELLS).contains(&height_cells)
        {
            return Err(PlanError::GridSize {
                width_cells,
                height_cells,
                max_width: Self::MAX_WIDTH_CELLS,
                max_height: Self::MAX_HEIGHT_CELLS,
            });
        }
        let b = bounds;
        let finite = [b.x_min_um, b.y_min_um, b.x_max_um, b.y_max_um]
            .iter()
            .all(|v| v.is_finite());
        if !finite || b.x_min_um >= b.x_max_um || b.y_min_um >= b.y_max_um {
            return Err(PlanError::GridBounds {
                x_min_um: b.x_min_um,
                y_min_um: b.y_min_um,
                x_max_um: b.x_max_um,
                y_max_um: b.y_max_um,
            });
        }
        Ok(GridSpec {
            bounds,
            width_cells,
            height_cells,
            dx_um: (b.x_max_um - b.x_min_um) / width_cells as f64,
            dy_um: (b.y_max_um - b.y_min_um) / height_cells as f64,
        })
    }

    pub fn bounds(&self) -> GridBounds {
        self.bounds
    }

    pub fn width_cells(&self) -> u32 {
        self.width_cells
    }

    pub fn height_cells(&self) -> u32 {
        self.height_cells
    }

    /// Cell width [um].
    pub fn dx_um(&self) -> f64 {
        self.dx_um
    }

    /// Cell height [um].
    pub fn dy_um(&self) -> f64 {
        self.dy_um
    }

    /// Number of cells.
    pub fn len(&self) -> usize {
        self.width_cells as usize * self.height_cells as usize
    }

    /// Never true (a grid has at least 2 x 2 cells); here for clippy's `len` convention.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Centre of cell `(i, j)`: `(x_min + (i + 0.5) dx, y_min + (j + 0.5) dy)` [um].
    pub fn centre_um(&self, cell: Cell) -> RigPointUm {
        RigPointUm::new(
            self.bounds.x_min_um + (cell.i as f64 + 0.5) * self.dx_um,
            self.bounds.y_min_um + (cell.j as f64 + 0.5) * self.dy_um,
        )
    }

    /// The cell whose centre is nearest to `p`, or `None` when `p` is not finite or lies
    /// outside the bounds.
    pub fn nearest_cell(&self, p: RigPointUm) -> Option<Cell> {
        if !(p.x.is_finite() && p.y.is_finite() && self.bounds.contains(p)) {
            return None;
        }
        let i = ((p.x - self.bounds.x_min_um) / self.dx_um).floor() as i64;
        let j = ((p.y - self.bounds.y_min_um) / self.dy_um).floor() as i64;
        Some(Cell {
            i: i.clamp(0, self.width_cells as i64 - 1) as u32,
            j: j.clamp(0, self.height_cells as i64 - 1) as u32,
        })
    }

    /// Like [`nearest_cell`](Self::nearest_cell) but with an error naming `what` (start, goal).
    pub fn snap(&self, what: &'static str, p: RigPointUm) -> Result<Cell, PlanError> {
        if !(p.x.is_finite() && p.y.is_finite()) {
            return Err(PlanError::NotFinite {
                what,
                x_um: p.x,
                y_um: p.y,
            });
        }
        self.nearest_cell(p).ok_or(PlanError::OutsideGrid {
            what,
            x_um: p.x,
            y_um: p.y,
            x_min_um: self.bounds.x_min_um,
            y_min_um: self.bounds.y_min_um,
            x_max_um: self.bounds.x_max_um,
            y_max_um: self.bounds.y_max_um,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cells_parse_with_a_comma_or_an_x() {
        assert_eq!(parse_cells("64,48"), Ok((64, 48)));
        assert_eq!(parse_cells("64x48"), Ok((64, 48)));
        assert_eq!(parse_cells(" 9 X 7 "), Ok((9, 7)));
        for bad in ["ten", "64", "64,-1", "1.5,2", "64,48,1", ""] {
            assert!(parse_cells(bad).is_err(), "{bad}");
        }
    }

    fn grid() -> GridSpec {
        let b = GridBounds {
            x_min_um: -64.0,
            y_min_um: -48.0,
            x_max_um: 64.0,
            y_max_um: 48.0,
        };
        GridSpec::new(b, 64, 48).unwrap()
    }

    #[test]
    fn centres_follow_the_formula() {
        let g = grid();
        assert_eq!(g.centre_um(Cell::new(0, 0)), RigPointUm::new(-63.0, -47.0));
        assert_eq!(g.centre_um(Cell::new(63, 47)), RigPointUm::new(63.0, 47.0));
    }

    #[test]
    fn snapping_picks_the_nearest_centre_and_refuses_outside() {
        let g = grid();
        assert_eq!(
            g.nearest_cell(RigPointUm::new(-63.9, -47.1)),
            Some(Cell::new(0, 0))
        );
        assert_eq!(
            g.nearest_cell(RigPointUm::new(64.0, 48.0)),
            Some(Cell::new(63, 47))
        );
        assert_eq!(
            g.nearest_cell(RigPointUm::new(0.1, 0.9)),
            Some(Cell::new(32, 24))
        );
        assert!(g
            .snap("goal", RigPointUm::new(65.0, 0.0))
            .unwrap_err()
            .to_string()
            .contains("goal"));
        assert!(matches!(
            g.snap("start", RigPointUm::new(f64::NAN, 0.0)),
            Err(PlanError::NotFinite { .. })
        ));
    }

    #[test]
    fn size_limits() {
        let b = grid().bounds();
        assert!(GridSpec::new(b, 1024, 768).is_ok());
        assert!(GridSpec::new(b, 1025, 768).is_err());
        assert!(GridSpec::new(b, 1, 10).is_err());
    }
}
