//! The path planner of thesis Part II III-B (appendix class `PathPlanner`): obstacles -> weight
//! map (`loadWalkabilityMap`) -> A* or any-angle search (`FindPath`) -> smoothing (`PostSmooth`)
//! -> waypoints in the rig frame (`LoadSetPointArray`), with the start and goal snapped to cells.
//!
//! Everything is reused between plans (map, search state, path buffers), so replanning every frame
//! allocates nothing once the buffers have grown.
//!
//! Pure: imports nothing from tokio, axum, serialport or wgpu.

use crate::geometry::{RigConfig, RigPointUm};

use super::planning_config::PlanningConfig;

use super::astar::AStar;
use super::grid_spec::{Cell, GridBounds, GridSpec};
use super::heuristic::Heuristic;
use super::obstacle::{validate_obstacles, Circle, Obstacle, ObstacleLimits};
use super::plan_error::PlanError;
use super::smoothing::{smooth_keeping, smooth_line_of_sight, Smoothing};
use super::theta_star::ThetaStar;
use super::time_astar::TimeAStar;
use super::time_objective::{segment_time_cost, MoveSpeeds, Objective, TimeModel};
use super::weight_map::WeightMap;

/// How to plan: the A* heuristic and what to do with its path.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct PlanOptions {
    /// Octile by default. The any-angle search uses its own (consistent) heuristic.
    pub heuristic: Heuristic,
    /// Thesis Algorithm 2 by default.
    pub smoothing: Smoothing,
    /// Distance by default; time needs the planner's [`TimeModel`].
    pub objective: Objective,
}

/// A plan: the waypoints the line-tracking controller follows.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Plan {
    /// Waypoints [um], rig frame: the snapped start's cell centre, the corners, the goal's cell
    /// centre.
    pub waypoints_um: Vec<RigPointUm>,
    /// The same waypoints as grid cells.
    pub cells: Vec<Cell>,
    /// Cost of the waypoint polyline in the thesis's units (10 per free orthogonal cell, 14 per
    /// free diagonal, plus weights); for `Smoothing::None` the A* cost itself.
    pub cost: f64,
    /// Cost of the unsmoothed A* path in the thesis's units (`None` for any-angle, which runs no
    /// A*).
    pub grid_cost: Option<f64>,
    /// Nodes the search expanded.
    pub expanded: u32,
    /// The start lay inside an obstacle and was moved to the nearest free cell.
    pub start_moved: bool,
    /// What the search minimised.
    pub objective: Objective,
    /// Length of the waypoint polyline [um].
    pub length_um: f64,
    /// Time the follower will take along the waypoints at its cruise speeds [s]
    /// ([`TimeModel::polyline_time_s`]); `None` when the planner has no time model.
    pub predicted_time_s: Option<f64>,
    /// For the time objective: the searched path's cost [s, with the clearance factors].
    pub time_cost_s: Option<f64>,
}

/// Weight map, searches and buffers for one grid.
#[derive(Debug)]
pub struct PathPlanner {
    map: WeightMap,
    limits: ObstacleLimits,
    astar: AStar,
    theta: ThetaStar,
    raw: Vec<Cell>,
    circles: Vec<Circle>,
    /// The time objective's model and its move table on this grid.
    time: Option<(TimeModel, MoveSpeeds)>,
    time_astar: TimeAStar,
}

impl PathPlanner {
    /// A planner over `grid` with `G_w,max = max_weight` and the given obstacle limits.
    pub fn new(grid: GridSpec, max_weight: u8, limits: ObstacleLimits) -> Self {
        PathPlanner {
            map: WeightMap::new(grid, max_weight),
            limits,
            astar: AStar::new(),
            theta: ThetaStar::new(),
            raw: Vec::new(),
            circles: Vec::new(),
            time: None,
            time_astar: TimeAStar::new(),
        }
    }

    /// A planner from `[planning]` and `[rig]` of the config over `bounds` (normally
    /// [`GridBounds::camera_view`]; a calibrated view once there is one), with
    /// `grid_width_cells x grid_height_cells` cells.
    pub fn from_settings(
        p: &PlanningConfig,
        rig: &RigConfig,
        bounds: GridBounds,
    ) -> Result<Self, PlanError> {
        let grid = GridSpec::new(bounds, p.grid_width_cells, p.grid_height_cells)?;
        let max_weight = p.max_weight.clamp(1, 255) as u8;
        Ok(PathPlanner::new(grid, max_weight, obstacle_limits(p, rig)))
    }

    pub fn map(&self) -> &WeightMap {
        &self.map
    }

    pub fn grid(&self) -> &GridSpec {
        self.map.grid()
    }

    pub fn limits(&self) -> ObstacleLimits {
        self.limits
    }

    /// The speeds the time objective and `predicted_time_s` use (`None`: neither).
    pub fn set_time_model(&mut self, model: Option<TimeModel>) {
        self.time = model.map(|m| {
            let speeds = MoveSpeeds::new(&m, self.map.grid());
            (m, speeds)
        });
    }

    pub fn time_model(&self) -> Option<&TimeModel> {
        self.time.as_ref().map(|(m, _)| m)
    }

    /// Validate the obstacles and rebuild the weight map for their positions at `time_s`.
    pub fn set_obstacles(&mut self, obstacles: &[Obstacle], time_s: f64) -> Result<(), PlanError> {
        validate_obstacles(obstacles, &self.limits)?;
        self.circles.clear();
        self.circles.extend(obstacles.iter().map(|o| o.at(time_s)));
        self.map.rebuild(&self.circles);
        Ok(())
    }

    /// Rebuild the weight map for circles the caller has already validated.
    pub fn set_circles(&mut self, circles: &[Circle]) {
        self.map.rebuild(circles);
    }

    /// Plan from `from_um` to `to_um` on the current map.
    pub fn plan(
        &mut self,
        from_um: RigPointUm,
        to_um: RigPointUm,
        options: PlanOptions,
    ) -> Result<Plan, PlanError> {
        let mut plan = Plan::default();
        self.plan_into(from_um, to_um, options, &mut plan)?;
        Ok(plan)
    }

    /// [`plan`](Self::plan) into a reused `Plan` (no allocation once its buffers have grown).
    pub fn plan_into(
        &mut self,
        from_um: RigPointUm,
        to_um: RigPointUm,
        options: PlanOptions,
        out: &mut Plan,
    ) -> Result<(), PlanError> {
        let grid = *self.map.grid();
        let mut start = grid.snap("start", from_um)?;
        let goal = grid.snap("goal", to_um)?;
        if !self.map.is_walkable(goal) {
            return Err(PlanError::GoalInsideObstacle {
                x_um: to_um.x,
                y_um: to_um.y,
            });
        }
        let start_moved = !self.map.is_walkable(start);
        if start_moved {
            start = self
                .map
                .nearest_walkable(start, from_um)
                .ok_or(PlanError::NoFreeCell)?;
        }
        let unreachable = |expanded: u32| PlanError::Unreachable {
            from_x_um: from_um.x,
            from_y_um: from_um.y,
            to_x_um: to_um.x,
            to_y_um: to_um.y,
            expanded,
        };
        out.cells.clear();
        out.time_cost_s = None;
        match (options.objective, options.smoothing) {
            (Objective::Time, smoothing) => {
                let (model, speeds) = self.time.as_ref().ok_or(PlanError::NoSpeedMap)?;
                if smoothing == Smoothing::AnyAngle {
                    return Err(PlanError::AnyAngleTime);
                }
                let stats = self
                    .time_astar
                    .search(&self.map, speeds, start, goal, &mut self.raw)
                    .map_err(|u| unreachable(u.expanded))?;
                let map = &self.map;
                let cost = |a: Cell, b: Cell| segment_time_cost(map, model, a, b);
                if smoothing == Smoothing::None {
                    out.cells.extend_from_slice(&self.raw);
                    out.time_cost_s = Some(stats.cost_s);
                } else {
                    smooth_keeping(map, &self.raw, &mut out.cells, cost);
                    out.time_cost_s = Some(out.cells.windows(2).map(|w| cost(w[0], w[1])).sum());
                }
                out.cost = map.polyline_cost(&out.cells) / 10.0;
                out.grid_cost = map.path_cost_tenths(&self.raw).map(|c| c as f64 / 10.0);
                out.expanded = stats.expanded;
            }
            (Objective::Distance, Smoothing::AnyAngle) => {
                let stats = self
                    .theta
                    .search(&self.map, start, goal, &mut self.raw)
                    .map_err(|u| unreachable(u.expanded))?;
                // Drop the corners that lie on a straight stretch.
                smooth_line_of_sight(&self.map, &self.raw, &mut out.cells);
                out.cost = self.map.polyline_cost(&out.cells) / 10.0;
                out.grid_cost = None;
                out.expanded = stats.expanded;
            }
            (Objective::Distance, smoothing) => {
                let stats = self
                    .astar
                    .search(&self.map, start, goal, options.heuristic, &mut self.raw)
                    .map_err(|u| unreachable(u.expanded))?;
                let grid_cost = stats.cost_tenths as f64 / 10.0;
                out.grid_cost = Some(grid_cost);
                out.expanded = stats.expanded;
                if smoothing == Smoothing::None {
                    out.cells.extend_from_slice(&self.raw);
                    out.cost = grid_cost;
                } else {
                    smooth_line_of_sight(&self.map, &self.raw, &mut out.cells);
                    out.cost = self.map.polyline_cost(&out.cells) / 10.0;
                }
            }
        }
        out.objective = options.objective;
        out.start_moved = start_moved;
        out.waypoints_um.clear();
        out.waypoints_um
            .extend(out.cells.iter().map(|&c| grid.centre_um(c)));
        out.length_um = out
            .waypoints_um
            .windows(2)
            .map(|w| (w[1] - w[0]).norm())
            .sum();
        out.predicted_time_s = self
            .time_model()
            .map(|m| m.polyline_time_s(&out.waypoints_um));
        Ok(())
    }
}

/// The obstacle limits of a config: reservoir half width and `planning.max_obstacles`.
pub fn obstacle_limits(planning: &PlanningConfig, rig: &RigConfig) -> ObstacleLimits {
    ObstacleLimits {
        half_width_um: rig.reservoir_width_um * 0.5,
        max_count: planning.max_obstacles,
    }
}
