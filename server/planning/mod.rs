//! Motion planning around circular virtual obstacles (thesis Part II section III): obstacles,
//! the A* weight map (Algorithm 1) and search, line-of-sight smoothing (Algorithm 2) and an
//! any-angle search, the potential field (eq. 22-24), and the combined planner that the control
//! loop calls each tick.
//!
//! | file | owns |
//! | --- | --- |
//! | `obstacle.rs` | [`Obstacle`] (static or moving), [`Circle`], validation ([`ObstacleError`]) |
//! | `grid_spec.rs` | [`GridSpec`], [`GridBounds`] (the camera view), [`Cell`], start/goal snapping |
//! | `weight_map.rs` | [`WeightMap`]: Algorithm 1, the 8-connected move graph, segment costs |
//! | `heuristic.rs` | [`Heuristic`]: Manhattan (eq. 25), Chebyshev, Euclidean, octile |
//! | `astar.rs` | [`AStar`]: the search, with reusable buffers |
//! | `smoothing.rs` | [`Smoothing`], [`smooth_line_of_sight`] (Algorithm 2) |
//! | `theta_star.rs` | [`ThetaStar`]: any-angle search |
//! | `time_objective.rs` | [`Objective`], [`SpeedField`], [`TimeModel`], [`MoveSpeeds`]: costing a path in follower time |
//! | `time_astar.rs` | [`TimeAStar`]: A* on the time objective |
//! | `path_planner.rs` | [`PathPlanner`]: obstacles -> map -> search -> waypoints ([`Plan`]) |
//! | `potential_field.rs` | [`PotentialField`]: eq. 22-24 -> a force direction request |
//! | `stuck_detector.rs` | [`StuckDetector`]: no progress = stuck in a local minimum |
//! | `combined_planner.rs` | [`CombinedPlanner`]: `update(position, obstacles, time)` per tick |
//! | `plan_error.rs` | [`PlanError`] |
//!
//! Units: rig frame in micrometres (origin at the reservoir centre, x right, y up). Costs: the
//! thesis's (10 per free orthogonal move, 14 per free diagonal, plus weights); internally tenths.
//! The time objective costs seconds (times the same clearance factors).
//!
//! Pure: nothing here imports tokio, axum, serialport or wgpu.

pub mod astar;
pub mod combined_planner;
pub mod grid_spec;
pub mod heuristic;
pub mod obstacle;
pub mod path_planner;
pub mod plan_error;
pub mod plan_report;
pub mod planning_config;
pub mod potential_field;
pub mod smoothing;
pub mod stuck_detector;
pub mod theta_star;
pub mod time_astar;
pub mod time_objective;
pub mod weight_map;

pub use astar::{AStar, SearchStats, Unreachable};
pub use combined_planner::{CombinedPlanner, PlanStep, PlannerMode, StepStatus};
pub use grid_spec::{parse_cells, Cell, CellsSyntaxError, GridBounds, GridSpec};
pub use heuristic::Heuristic;
pub use obstacle::{
    validate_obstacles, Circle, Obstacle, ObstacleError, ObstacleLimits, ObstacleMotion,
};
pub use path_planner::{obstacle_limits, PathPlanner, Plan, PlanOptions};
pub use plan_error::PlanError;
pub use plan_report::PlanReport;
pub use planning_config::PlanningConfig;
pub use potential_field::{PotentialField, PotentialRequest};
pub use smoothing::{smooth_keeping, smooth_line_of_sight, Smoothing};
pub use stuck_detector::StuckDetector;
pub use theta_star::{AnyAngleStats, ThetaStar};
pub use time_astar::{TimeAStar, TimeSearchStats};
pub use time_objective::{MoveSpeeds, Objective, SpeedField, TimeModel};
pub use weight_map::WeightMap;
