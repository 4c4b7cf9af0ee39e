//! The force-authority map (issue 14): for every cell of a grid and D directions (default 72,
//! every 5 deg counter-clockwise from +x), the largest bead speed reachable *exactly* in that
//! direction with every |current| <= the limit, and the field |B| and grad(B^2) per cell for
//! given currents.
//!
//! The problem per cell and direction u is the allocator's largest-force query (PHYSICS.md
//! "Force on the particle": F_k(I) = I^T Q_k I; [`crate::control::OptimalAllocator`]'s exact
//! face enumeration); the speed is |F| / drag. It is solved by a backend behind
//! [`AuthorityBackend`]: [`CpuAuthority`] here (the reference and the fallback), or the wgpu
//! compute shaders of `crate::gpu` (Edge), the same algorithm in f32 on the normalised problem.
//!
//! Pure: imports nothing from tokio, axum, serialport or wgpu, nor from `config`.

mod cpu;

pub use cpu::CpuAuthority;

use std::f64::consts::TAU;

use nalgebra::{Matrix4, Vector2};

use crate::control::{ForceMap, Path};
use crate::physics::{CoilFields, Currents, ForceModel};
use crate::planning::{Cell, GridSpec};

/// Directions of the map by default: every 5 deg.
pub const DEFAULT_DIRECTIONS: usize = 72;

/// The grid of the map the loop uses (speed schedule, time objective) and the page shows: 32 x 24
/// cells over the camera view, about 75 um each, finer than the authority varies (PHYSICS.md:
/// grad B^2 changes by 46 % over the whole view).
pub const SPEED_MAP_CELLS: (u32, u32) = (32, 24);

/// What went wrong computing a map.
#[derive(Debug, thiserror::Error)]
pub enum AuthorityError {
    #[error("authority backend {backend}: {message}")]
    Backend {
        backend: &'static str,
        message: String,
    },
    #[error("authority map needs 1 to 3600 directions, got {0}")]
    Directions(usize),
    #[error("authority map grid: {0}")]
    Grid(#[from] crate::planning::PlanError),
}

/// One cell's problem: its force map, and the same map normalised as the allocator solves it
/// (currents over the limit, forces over `force_scale`), which keeps every entry O(1) so f32
/// on a GPU loses nothing that matters.
#[derive(Clone, Debug)]
pub struct CellProblem {
    pub map: ForceMap,
    /// Q_k * limit^2 / force_scale (dimensionless).
    pub scaled_q: [Matrix4<f64>; 2],
    /// force_scale / drag [um/s]: a scaled force r moves the bead at r * this.
    pub speed_scale_um_s: f64,
}

impl CellProblem {
    pub fn new(map: ForceMap) -> CellProblem {
        let l2 = map.limit_a * map.limit_a;
        let force_scale = ((map.q[0].norm() + map.q[1].norm()) * l2).max(f64::MIN_POSITIVE);
        CellProblem {
            scaled_q: [map.q[0] * (l2 / force_scale), map.q[1] * (l2 / force_scale)],
            speed_scale_um_s: force_scale / map.drag_n_s_per_m * 1e6,
            map,
        }
    }

    pub fn at(model: &ForceModel, position_um: Vector2<f64>, limit_a: f64) -> CellProblem {
        CellProblem::new(ForceMap::at(model, position_um, limit_a))
    }
}

/// |B| and grad(B^2) at one cell for given currents.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct FieldCell {
    /// |B| [mT].
    pub b_mt: f64,
    /// grad(B^2) [mT^2/mm].
    pub grad_b2_mt2_per_mm: [f64; 2],
}

/// Something that solves many cells at once: the CPU here, or wgpu (`crate::gpu`).
pub trait AuthorityBackend: Send + Sync {
    /// For reports: "cpu", "wgpu-gpu" (a real GPU) or "wgpu-cpu-adapter" (lavapipe).
    fn name(&self) -> &'static str;
    /// One line for logs: the backend and its adapter.
    fn describe(&self) -> String;
    /// Largest speed [um/s] per cell and direction, `out[cell * directions.len() + d]`.
    fn max_speeds_um_s(
        &self,
        cells: &[CellProblem],
        directions: &[Vector2<f64>],
    ) -> Result<Vec<f64>, AuthorityError>;
    /// |B| and grad(B^2) per cell for `currents` [A].
    fn field_cells(
        &self,
        cells: &[CoilFields],
        currents: &Currents,
    ) -> Result<Vec<FieldCell>, AuthorityError>;
}

/// D unit directions, `k * 360 / D` deg counter-clockwise from +x.
pub fn directions(count: usize) -> Result<Vec<Vector2<f64>>, AuthorityError> {
    if !(1..=3600).contains(&count) {
        return Err(AuthorityError::Directions(count));
    }
    Ok((0..count)
        .map(|k| {
            let (s, c) = (TAU * k as f64 / count as f64).sin_cos();
            Vector2::new(c, s)
        })
        .collect())
}

/// Cells of `grid` in map order: row by row from the bottom (`index = j * width + i`).
pub fn grid_cells(grid: &GridSpec) -> impl Iterator<Item = Cell> + '_ {
    (0..grid.height_cells())
        .flat_map(move |j| (0..grid.width_cells()).map(move |i| Cell::new(i, j)))
}

/// The largest speed [um/s] in each of `count` directions at one point.
pub fn speeds_at(
    model: &ForceModel,
    position_um: Vector2<f64>,
    limit_a: f64,
    count: usize,
    backend: &dyn AuthorityBackend,
) -> Result<Vec<f64>, AuthorityError> {
    let cell = CellProblem::at(model, position_um, limit_a);
    backend.max_speeds_um_s(std::slice::from_ref(&cell), &directions(count)?)
}

/// The map over a grid.
#[derive(Clone, Debug)]
pub struct AuthorityMap {
    pub grid: GridSpec,
    pub directions: usize,
    /// Largest speed [um/s], `[(j * width + i) * directions + d]`.
    pub speeds_um_s: Vec<f64>,
    /// The backend that computed it ([`AuthorityBackend::name`]).
    pub backend: &'static str,
}

impl AuthorityMap {
    /// The map of `grid` for the bead of `model`, currents within `limit_a`.
    pub fn compute(
        model: &ForceModel,
        grid: GridSpec,
        limit_a: f64,
        count: usize,
        backend: &dyn AuthorityBackend,
    ) -> Result<AuthorityMap, AuthorityError> {
        let dirs = directions(count)?;
        let cells: Vec<CellProblem> = grid_cells(&grid)
            .map(|c| CellProblem::at(model, grid.centre_um(c), limit_a))
            .collect();
        Ok(AuthorityMap {
            grid,
            directions: count,
            speeds_um_s: backend.max_speeds_um_s(&cells, &dirs)?,
            backend: backend.name(),
        })
    }

    /// The map the loop uses and the page shows: the nominal camera view at
    /// [`SPEED_MAP_CELLS`], [`DEFAULT_DIRECTIONS`] directions.
    pub fn over_camera_view(
        model: &ForceModel,
        camera: &crate::geometry::CameraConfig,
        limit_a: f64,
        backend: &dyn AuthorityBackend,
    ) -> Result<AuthorityMap, AuthorityError> {
        let view = crate::planning::GridBounds::camera_view(camera);
        let grid = GridSpec::new(view, SPEED_MAP_CELLS.0, SPEED_MAP_CELLS.1)?;
        AuthorityMap::compute(model, grid, limit_a, DEFAULT_DIRECTIONS, backend)
    }

    /// The speeds of one cell, direction by direction.
    pub fn cell_speeds(&self, cell: Cell) -> &[f64] {
        let k = (cell.j * self.grid.width_cells() + cell.i) as usize * self.directions;
        &self.speeds_um_s[k..k + self.directions]
    }

    /// The reachable speed [um/s] at `p_um` towards `direction`: the nearest cell, linear between
    /// its two neighbouring directions. A point off the grid takes the nearest edge cell's speeds
    /// (a calibrated view is a little larger or smaller than the nominal one the map covers):
    /// unknown is never taken as fast. `None` for a point or direction that is not finite, or a
    /// zero direction.
    pub fn speed_along(&self, p_um: Vector2<f64>, direction: Vector2<f64>) -> Option<f64> {
        let n = direction.norm();
        if !n.is_finite() || n == 0.0 || !(p_um.x.is_finite() && p_um.y.is_finite()) {
            return None;
        }
        let b = self.grid.bounds();
        let inside = Vector2::new(
            p_um.x.clamp(b.x_min_um, b.x_max_um),
            p_um.y.clamp(b.y_min_um, b.y_max_um),
        );
        let cell = self.grid.nearest_cell(inside)?;
        let speeds = self.cell_speeds(cell);
        let d = self.directions as f64;
        let t = (direction.y.atan2(direction.x).rem_euclid(TAU) / TAU * d).min(d);
        let k0 = (t.floor() as usize) % self.directions;
        let k1 = (k0 + 1) % self.directions;
        let f = t - t.floor();
        Some(speeds[k0] * (1.0 - f) + speeds[k1] * f)
    }
}

/// |B| and grad(B^2) of every cell of `grid` for `currents`.
pub fn field_map(
    model: &ForceModel,
    grid: &GridSpec,
    currents: &Currents,
    backend: &dyn AuthorityBackend,
) -> Result<Vec<FieldCell>, AuthorityError> {
    let fields: Vec<CoilFields> = grid_cells(grid)
        .map(|c| model.field.coil_fields(grid.centre_um(c) * 1e-6))
        .collect();
    backend.field_cells(&fields, currents)
}

impl crate::planning::SpeedField for AuthorityMap {
    fn speed_along(&self, p_um: Vector2<f64>, direction: Vector2<f64>) -> Option<f64> {
        AuthorityMap::speed_along(self, p_um, direction)
    }
}

/// The path follower's cruise cap per segment [um/s] (issue 14 item 4): `margin` times the
/// slowest speed the map gives along the segment's direction at points every `step_um` along it
/// (both ends included; [`crate::planning::SpeedField::slowest_along`], which the time objective
/// costs segments with too).
pub fn speed_schedule(map: &AuthorityMap, path: &Path, margin: f64, step_um: f64) -> Vec<f64> {
    use crate::planning::SpeedField;
    (0..path.segment_count())
        .map(|k| {
            path.segment(k)
                .and_then(|(from, to)| map.slowest_along(from, to, step_um))
                .map_or(f64::INFINITY, |v| v * margin)
        })
        .collect()
}
