//! Planning on demand (`POST plan`, `GET costmap`): A* on the weight map from the bead to the
//! target, the potential field's streamline, the weight map for display (built off the loop).

use nalgebra::Vector2;

use super::commands::{CommandError, CostMap, PlanPreview, PlannerChoice};
use super::loop_core::{camera_bounds, LoopCore};
use super::telemetry::Telemetry;
use super::timing::TickClock;
use crate::config::Config;
use crate::planning::{Objective, Obstacle, PathPlanner, PlanOptions, PlanReport, PotentialField};

/// The A* weight map (thesis Algorithm 1) a viewer sees, for the obstacles and the calibration
/// of telemetry `t`, built on a planner of its own: nothing a viewer asks for is computed on the
/// loop thread (issue 11), and the map is the one the loop's planner would build at that instant.
pub fn cost_map_of(config: &Config, t: &Telemetry) -> Result<CostMap, CommandError> {
    let bounds = camera_bounds(config, &t.calibration.transform);
    let mut planner = PathPlanner::from_settings(&config.planning, &config.rig, bounds)
        .map_err(|e| CommandError::conflict(e.to_string()))?;
    let obstacles: Vec<Obstacle> = t
        .obstacles
        .iter()
        .map(|o| Obstacle {
            x_um: o.base_x_um,
            y_um: o.base_y_um,
            radius_um: o.radius_um,
            boundary_um: o.boundary_um,
            motion: o.motion,
        })
        .collect();
    planner
        .set_obstacles(&obstacles, t.time_s)
        .map_err(|e| CommandError::invalid("obstacles", e.to_string()))?;
    let grid = planner.grid();
    let (w, h) = (grid.width_cells(), grid.height_cells());
    let b = grid.bounds();
    let map = planner.map();
    let mut weights = Vec::with_capacity((w * h) as usize);
    for j in 0..h {
        for i in 0..w {
            weights.push(
                map.weight(crate::planning::Cell::new(i, j))
                    .map_or(-1, i16::from),
            );
        }
    }
    Ok(CostMap {
        width_cells: w,
        height_cells: h,
        x_min_um: b.x_min_um,
        y_min_um: b.y_min_um,
        x_max_um: b.x_max_um,
        y_max_um: b.y_max_um,
        weights,
        max_weight: config.planning.max_weight,
    })
}

impl LoopCore {
    /// Plan from the bead to the target minimising `objective` (`Time` for A* only); `clock`
    /// times the planning for the reply.
    pub fn plan(
        &mut self,
        planner: PlannerChoice,
        objective: Objective,
        clock: &dyn TickClock,
    ) -> Result<PlanPreview, CommandError> {
        if objective == Objective::Time && planner != PlannerChoice::Astar {
            return Err(CommandError::invalid(
                "objective",
                "the time objective plans with astar only (potential and combined plan distance)",
            ));
        }
        let from = self.position_um().ok_or_else(|| {
            CommandError::conflict("the bead is not tracked: select a particle first")
        })?;
        let to = self
            .scene
            .target_um
            .ok_or_else(|| CommandError::conflict("no target set: PUT target first"))?;
        let started = clock.monotonic_s();
        let preview = match planner {
            PlannerChoice::Astar | PlannerChoice::Combined => {
                self.path_planner
                    .set_obstacles(&self.scene.obstacles, self.timer.time_s)
                    .map_err(|e| CommandError::invalid("obstacles", e.to_string()))?;
                let options = PlanOptions {
                    heuristic: self.config.planning.heuristic,
                    smoothing: self.config.planning.smoothing,
                    objective,
                };
                let plan = self
                    .path_planner
                    .plan(from, to, options)
                    .map_err(|e| CommandError::conflict(e.to_string()))?;
                self.scene.planned_path_um = plan.waypoints_um.clone();
                let mut revision = self.revisions.waypoints;
                if planner == PlannerChoice::Astar {
                    revision = self.set_waypoints(plan.waypoints_um.clone(), false)?;
                }
                PlanPreview {
                    planner,
                    plan: PlanReport::of_plan(&plan, options, self.path_planner.grid()),
                    stuck: false,
                    duration_ms: (clock.monotonic_s() - started) * 1e3,
                    waypoints_revision: revision,
                }
            }
            PlannerChoice::Potential => {
                let (path, stuck) = self.potential_streamline(from, to);
                self.scene.planned_path_um = path.clone();
                PlanPreview {
                    planner,
                    plan: PlanReport::of_path(&path),
                    stuck,
                    duration_ms: (clock.monotonic_s() - started) * 1e3,
                    waypoints_revision: self.revisions.waypoints,
                }
            }
        };
        Ok(preview)
    }

    /// Where the potential field alone leads from `from` (10 um steps along the request), and
    /// whether it stalls in a local minimum before the target (thesis Fig. 14).
    fn potential_streamline(
        &self,
        from: Vector2<f64>,
        to: Vector2<f64>,
    ) -> (Vec<Vector2<f64>>, bool) {
        let field = PotentialField::from_config(&self.config.planning);
        let circles: Vec<_> = self
            .scene
            .obstacles
            .iter()
            .map(|o| o.at(self.timer.time_s))
            .collect();
        let step_um = 10.0;
        let mut p = from;
        let mut path = vec![p];
        for _ in 0..2000 {
            if (to - p).norm() <= self.config.planning.arrival_radius_um.max(step_um) {
                path.push(to);
                return (path, false);
            }
            let r = field.evaluate(p, to, &circles);
            if r.in_equilibrium || r.request.norm() < 1e-6 {
                return (path, true);
            }
            p += r.request.normalize() * step_um;
            if path.len() > 20 && (p - path[path.len() - 20]).norm() < 2.0 * step_um {
                // Circling in place: a local minimum.
                return (path, true);
            }
            path.push(p);
        }
        (path, true)
    }
}
