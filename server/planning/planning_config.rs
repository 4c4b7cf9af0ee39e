//! The planning settings (thesis Part II section III), with units and defaults in the doc
//! comments and `validate` beside them.

use serde::{Deserialize, Serialize};

use crate::params::{count_in, in_range, non_negative, positive, ParamResult};

/// Motion planning around virtual obstacles (thesis Part II section III; `server/planning/`).
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct PlanningConfig {
    /// A* grid columns over the camera's field of view [cells], 2..=1024. Default 64 (thesis).
    pub grid_width_cells: u32,
    /// A* grid rows [cells], 2..=768. Default 48 (thesis).
    pub grid_height_cells: u32,
    /// G_w,max of thesis Algorithm 1: the weight at an obstacle's edge, falling linearly to 0 at
    /// its boundary [cost units; a free orthogonal move costs 10], 1..=255. Default 100.
    pub max_weight: u32,
    /// Most obstacles accepted at once, 1..=1024. Default 32.
    pub max_obstacles: usize,
    /// A* heuristic: "octile" (default; optimal), "manhattan" (thesis eq. 25), "chebyshev",
    /// "euclidean".
    pub heuristic: crate::planning::Heuristic,
    /// Waypoints from the A* path: "los" (default; thesis Algorithm 2), "none", "any-angle".
    pub smoothing: crate::planning::Smoothing,
    /// What `POST plan` with A* minimises unless the request says: "distance" (default; the
    /// thesis) or "time" (travel time at the speeds of the force-authority map).
    pub objective: crate::planning::Objective,
    /// "combined" (default; A* waypoints as sub-targets of the potential field, thesis III-C) or
    /// "potential" (the field alone, towards the goal; falls back to A* sub-targets when stuck).
    pub mode: crate::planning::PlannerMode,
    /// F_a, the homogeneous attraction to the (sub-)target [relative units; only the ratio to
    /// `repulsion` matters; a request of length 1 is F_a]. Default 40 (thesis IV-3).
    pub attraction: f64,
    /// F_r of thesis eq. 23, the repulsion at an obstacle's edge [same units]. Default 40.
    pub repulsion: f64,
    /// The field is "in equilibrium" (a local minimum, thesis Fig. 14) when its magnitude is below
    /// this fraction of `attraction` away from the target [fraction], 0..=1. Default 0.1.
    pub equilibrium_fraction: f64,
    /// A sub-target counts as reached within this distance [um]. Default 50.
    pub switch_radius_um: f64,
    /// The goal counts as reached within this distance [um]. Default 20.
    pub arrival_radius_um: f64,
    /// The bead is stuck when it stays within `stuck_distance_um` for this long [s]. Default 3.
    pub stuck_time_s: f64,
    /// See `stuck_time_s` [um]. Default 30.
    pub stuck_distance_um: f64,
    /// Replan when an obstacle has moved this far since the last plan [um]. Default 10.
    pub replan_distance_um: f64,
    /// A replan slower than this [ms] throttles replanning to once per
    /// `throttled_replan_interval_s`; the potential field avoids moving obstacles in between.
    /// The time is the replan's cost model (`replan_ns_per_node` per expanded node), never a
    /// clock reading, so the planner decides the same on any machine. Default 10.
    pub replan_budget_ms: f64,
    /// What one expanded A* node costs, for the replan budget [ns]. Default 30: the A*
    /// benchmark (`cargo bench --bench planning`) measured 17 ns per node at 64 x 48, 23 at
    /// 256 x 192 and 33 at 1024 x 768 cells, smoothing included. Any-angle smoothing costs more
    /// per node; raise it when using `smoothing = "any-angle"`.
    pub replan_ns_per_node: f64,
    /// See `replan_budget_ms` [s]. Default 1.
    pub throttled_replan_interval_s: f64,
}

impl Default for PlanningConfig {
    fn default() -> Self {
        PlanningConfig {
            grid_width_cells: 64,
            grid_height_cells: 48,
            max_weight: 100,
            max_obstacles: 32,
            heuristic: crate::planning::Heuristic::Octile,
            smoothing: crate::planning::Smoothing::LineOfSight,
            objective: crate::planning::Objective::Distance,
            mode: crate::planning::PlannerMode::Combined,
            attraction: 40.0,
            repulsion: 40.0,
            equilibrium_fraction: 0.1,
            switch_radius_um: 50.0,
            arrival_radius_um: 20.0,
            stuck_time_s: 3.0,
            stuck_distance_um: 30.0,
            replan_distance_um: 10.0,
            replan_budget_ms: 10.0,
            replan_ns_per_node: 30.0,
            throttled_replan_interval_s: 1.0,
        }
    }
}

impl PlanningConfig {
    pub fn validate(&self) -> ParamResult {
        count_in("grid_width_cells", self.grid_width_cells as usize, 2, 1024)?;
        count_in("grid_height_cells", self.grid_height_cells as usize, 2, 768)?;
        count_in("max_weight", self.max_weight as usize, 1, 255)?;
        count_in("max_obstacles", self.max_obstacles, 1, 1024)?;
        positive("attraction", self.attraction)?;
        non_negative("repulsion", self.repulsion)?;
        in_range("equilibrium_fraction", self.equilibrium_fraction, 0.0, 1.0)?;
        non_negative("switch_radius_um", self.switch_radius_um)?;
        non_negative("arrival_radius_um", self.arrival_radius_um)?;
        positive("stuck_time_s", self.stuck_time_s)?;
        non_negative("stuck_distance_um", self.stuck_distance_um)?;
        non_negative("replan_distance_um", self.replan_distance_um)?;
        positive("replan_budget_ms", self.replan_budget_ms)?;
        positive("replan_ns_per_node", self.replan_ns_per_node)?;
        positive(
            "throttled_replan_interval_s",
            self.throttled_replan_interval_s,
        )
    }
}
