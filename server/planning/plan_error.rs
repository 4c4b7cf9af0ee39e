//! Why a plan could not be made. Every variant carries the numbers and names what is wrong, so
//! the CLI and the API can pass the message on as it is.
//!
//! Pure: imports nothing from tokio, axum, serialport or wgpu.

use super::obstacle::ObstacleError;

#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum PlanError {
    #[error(
        "grid of {width_cells} x {height_cells} cells: each side must be between 2 and {max_width} x {max_height}"
    )]
    GridSize {
        width_cells: u32,
        height_cells: u32,
        max_width: u32,
        max_height: u32,
    },
    #[error(
        "grid bounds x {x_min_um}..{x_max_um} um, y {y_min_um}..{y_max_um} um: must be finite with min < max"
    )]
    GridBounds {
        x_min_um: f64,
        y_min_um: f64,
        x_max_um: f64,
        y_max_um: f64,
    },
    #[error("{what} ({x_um}, {y_um}) um is not a finite point")]
    NotFinite {
        what: &'static str,
        x_um: f64,
        y_um: f64,
    },
    #[error(
        "{what} ({x_um}, {y_um}) um lies outside the planning grid (x {x_min_um}..{x_max_um} um, y {y_min_um}..{y_max_um} um)"
    )]
    OutsideGrid {
        what: &'static str,
        x_um: f64,
        y_um: f64,
        x_min_um: f64,
        y_min_um: f64,
        x_max_um: f64,
        y_max_um: f64,
    },
    #[error("time_s is {time_s}, not a finite number")]
    TimeNotFinite { time_s: f64 },
    #[error("goal ({x_um}, {y_um}) um lies inside an obstacle: no path")]
    GoalInsideObstacle { x_um: f64, y_um: f64 },
    #[error("no free cell in the grid: obstacles cover all of it")]
    NoFreeCell,
    #[error(
        "no path from ({from_x_um}, {from_y_um}) um to ({to_x_um}, {to_y_um}) um: the goal is unreachable ({expanded} cells searched)"
    )]
    Unreachable {
        from_x_um: f64,
        from_y_um: f64,
        to_x_um: f64,
        to_y_um: f64,
        expanded: u32,
    },
    #[error(
        "the time objective needs the force-authority map, and this planner has none yet (it is computed once, off the loop: try again shortly)"
    )]
    NoSpeedMap,
    #[error(
        "the any-angle search minimises distance only: plan with objective time and smoothing los or none"
    )]
    AnyAngleTime,
    #[error(transparent)]
    Obstacle(#[from] ObstacleError),
}
