//! One plan as it is reported: by `microsteer plan --json` and, inside the API's
//! `PlanPreview` (which adds the planner, the streamline's stall, the planning time and the
//! waypoints' revision), by `POST /api/v1/plan` and the socket's `plan`. One type, built from
//! a [`Plan`] by one function, so the two reports cannot drift apart. Units are in the field
//! names; the JSON keys are the field names.

use serde::Serialize;

use super::{GridSpec, Heuristic, Objective, Plan, PlanOptions, Smoothing};
use crate::geometry::RigPointUm;

/// A planned path and what it cost. The A* fields are `null` for a path no A* planned (the
/// potential field's streamline).
#[derive(Clone, Debug, PartialEq, Serialize, utoipa::ToSchema)]
pub struct PlanReport {
    /// The waypoints, rig frame [um].
    pub path_um: Vec<[f64; 2]>,
    /// Cost of the waypoint polyline in the thesis's units (10 per free orthogonal cell, 14 per
    /// free diagonal, plus weights); `null` for the potential streamline.
    pub cost: Option<f64>,
    /// Nodes the search expanded; `null` for the potential streamline.
    pub expanded: Option<u32>,
    /// Cost of the unsmoothed A* path in the thesis's units; `null` for any-angle (no A*) and
    /// the potential streamline.
    pub grid_cost: Option<f64>,
    /// The start lay inside an obstacle and was moved to the nearest free cell.
    pub start_moved: bool,
    /// The planner's grid, cells across and down; `null` for the potential streamline.
    pub grid: Option<[u32; 2]>,
    /// The A* heuristic; `null` for the potential streamline.
    pub heuristic: Option<Heuristic>,
    /// How the A* path became waypoints; `null` for the potential streamline.
    pub smooth: Option<Smoothing>,
    /// What the plan minimised.
    pub objective: Objective,
    /// Length of the path [um].
    pub length_um: f64,
    /// Time the path follower will take along the path at its cruise speeds, capped by the
    /// force-authority map (no acceleration, corners at speed) [s]; `null` without the map, and
    /// for the potential streamline.
    pub predicted_time_s: Option<f64>,
}

fn pair(p: RigPointUm) -> [f64; 2] {
    [p.x, p.y]
}

impl PlanReport {
    /// The report of an A* (or any-angle) plan made with `options` on `grid`.
    pub fn of_plan(plan: &Plan, options: PlanOptions, grid: &GridSpec) -> PlanReport {
        PlanReport {
            path_um: plan.waypoints_um.iter().copied().map(pair).collect(),
            cost: Some(plan.cost),
            expanded: Some(plan.expanded),
            grid_cost: plan.grid_cost,
            start_moved: plan.start_moved,
            grid: Some([grid.width_cells(), grid.height_cells()]),
            heuristic: Some(options.heuristic),
            smooth: Some(options.smoothing),
            objective: plan.objective,
            length_um: plan.length_um,
            predicted_time_s: plan.predicted_time_s,
        }
    }

    /// The report of a path no A* planned (the potential field's streamline): its length, the
    /// distance objective, no cost.
    pub fn of_path(path_um: &[RigPointUm]) -> PlanReport {
        PlanReport {
            path_um: path_um.iter().copied().map(pair).collect(),
            cost: None,
            expanded: None,
            grid_cost: None,
            start_moved: false,
            grid: None,
            heuristic: None,
            smooth: None,
            objective: Objective::Distance,
            length_um: path_um.windows(2).map(|w| (w[1] - w[0]).norm()).sum(),
            predicted_time_s: None,
        }
    }
}
