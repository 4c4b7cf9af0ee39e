//! The combined planner of thesis Part II III-C, called once per control tick: A* waypoints serve
//! as sub-targets of the potential field (section III-A), a sub-target inside an obstacle is
//! passed over for the first one outside all obstacles, and the path is replanned online when the
//! obstacles move, as long as replanning fits in the frame budget. Between replans (or when they
//! are too slow) the potential field keeps the bead off the moving obstacles.
//!
//! In `PlannerMode::Potential` the field pulls straight at the goal (the thesis's pure potential
//! method); when the bead gets stuck in a local minimum (Fig. 14) the planner escapes by switching
//! to A* sub-targets for the rest of the way.
//!
//! [`CombinedPlanner::update`] costs O(obstacles) on a tick without replanning, plus one weight
//! map rebuild and one A* search (about 10-20 us on the default 64 x 48 grid) when it replans.
//!
//! Pure: imports nothing from tokio, axum, serialport or wgpu, and reads no clock: how long a
//! replan takes is its cost model (`planning.replan_ns_per_node` per expanded node), so the
//! same run replans the same on any machine.

use serde::{Deserialize, Serialize};

use crate::geometry::{RigConfig, RigPointUm};

use super::planning_config::PlanningConfig;

use super::grid_spec::GridBounds;
use super::obstacle::{validate_obstacles, Circle, Obstacle};
use super::path_planner::{PathPlanner, Plan, PlanOptions};
use super::plan_error::PlanError;
use super::potential_field::PotentialField;
use super::stuck_detector::StuckDetector;

/// Which method steers.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PlannerMode {
    /// The field alone, towards the goal; A* sub-targets only to escape a local minimum.
    Potential,
    /// A* waypoints as sub-targets of the field (thesis III-C).
    #[default]
    Combined,
}

/// What the planner is doing this tick.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, utoipa::ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum StepStatus {
    /// No goal set: the request is zero.
    NoGoal,
    /// Steering towards `target_um`.
    Following,
    /// Within `arrival_radius_um` of the goal: the request is zero.
    Arrived,
    /// A* finds no path now (goal walled off or inside an obstacle): the field pulls straight at
    /// the goal while the planner keeps trying.
    NoPath,
}

/// The planner's answer for one tick: what the controller should ask for.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PlanStep {
    /// Force direction request in the rig frame, length in [0, 1]: 1 is the largest force the
    /// controller allows in that direction (see `potential_field`).
    pub request: nalgebra::Vector2<f64>,
    /// The (sub-)target the field pulls towards [um], `None` without a goal.
    pub target_um: Option<RigPointUm>,
    /// Index of that sub-target in [`CombinedPlanner::waypoints`] (`None` when it is the goal
    /// itself outside a plan).
    pub waypoint_index: Option<usize>,
    pub status: StepStatus,
    /// A new A* plan was made this tick.
    pub replanned: bool,
    /// The field is balanced here (a local minimum or saddle, thesis Fig. 14).
    pub local_minimum: bool,
    /// The bead made no progress for `stuck_time_s`; the planner escapes (replans, or in
    /// potential mode switches to A* sub-targets).
    pub stuck: bool,
    /// Potential mode has fallen back to A* sub-targets.
    pub escaping: bool,
    /// The bead is inside an obstacle (the request points out of it).
    pub inside_obstacle: bool,
}

/// Per-tick planner: goal, current plan, obstacle snapshot, stuck watch.
#[derive(Debug)]
pub struct CombinedPlanner {
    params: PlanningConfig,
    planner: PathPlanner,
    field: PotentialField,
    options: PlanOptions,
    goal: Option<RigPointUm>,
    plan: Plan,
    has_plan: bool,
    next: usize,
    planned: Vec<Circle>,
    circles: Vec<Circle>,
    last_plan_time_s: Option<f64>,
    last_plan_duration_s: f64,
    stuck: StuckDetector,
    escaping: bool,
    force_replan: bool,
}

impl CombinedPlanner {
    /// From `[planning]` and `[rig]` of the config, over `bounds` (the camera view).
    pub fn new(
        planning: &PlanningConfig,
        rig: &RigConfig,
        bounds: GridBounds,
    ) -> Result<Self, PlanError> {
        let p = planning.clone();
        Ok(CombinedPlanner {
            planner: PathPlanner::from_settings(planning, rig, bounds)?,
            field: PotentialField::from_config(&p),
            // The combined planner replans as obstacles move: distance, on the weight map alone.
            options: PlanOptions {
                heuristic: p.heuristic,
                smoothing: p.smoothing,
                objective: crate::planning::Objective::Distance,
            },
            stuck: StuckDetector::new(p.stuck_time_s, p.stuck_distance_um),
            params: p,
            goal: None,
            plan: Plan::default(),
            has_plan: false,
            next: 0,
            planned: Vec::new(),
            circles: Vec::new(),
            last_plan_time_s: None,
            last_plan_duration_s: 0.0,
            escaping: false,
            force_replan: false,
        })
    }

    /// Steer to `goal_um` from now on (it must lie in the planning grid). Drops the old plan.
    pub fn set_goal(&mut self, goal_um: RigPointUm) -> Result<(), PlanError> {
        self.planner.grid().snap("goal", goal_um)?;
        self.goal = Some(goal_um);
        self.clear_plan();
        Ok(())
    }

    /// Stop steering: requests are zero until the next goal.
    pub fn clear_goal(&mut self) {
        self.goal = None;
        self.clear_plan();
    }

    fn clear_plan(&mut self) {
        self.has_plan = false;
        self.plan.waypoints_um.clear();
        self.plan.cells.clear();
        self.next = 0;
        self.escaping = false;
        self.force_replan = false;
        self.stuck.reset();
    }

    pub fn goal(&self) -> Option<RigPointUm> {
        self.goal
    }

    /// The waypoints of the current plan [um] (empty without one), for display and for the
    /// line-tracking controller.
    pub fn waypoints(&self) -> &[RigPointUm] {
        if self.has_plan {
            &self.plan.waypoints_um
        } else {
            &[]
        }
    }

    /// The current plan, if any.
    pub fn plan(&self) -> Option<&Plan> {
        self.has_plan.then_some(&self.plan)
    }

    /// Wall time the last replan took [s].
    pub fn last_plan_duration_s(&self) -> f64 {
        self.last_plan_duration_s
    }

    /// The weight map of the last plan.
    pub fn path_planner(&self) -> &PathPlanner {
        &self.planner
    }

    fn obstacles_moved(&self) -> bool {
        let tol = self.params.replan_distance_um;
        self.circles.len() != self.planned.len()
            || self.circles.iter().zip(&self.planned).any(|(a, b)| {
                (a.centre_um() - b.centre_um()).norm() > tol
                    || a.radius_um != b.radius_um
                    || a.boundary_um != b.boundary_um
            })
    }

    fn replan_allowed(&self, time_s: f64) -> bool {
        match self.last_plan_time_s {
            None => true,
            Some(t) => {
                self.last_plan_duration_s * 1e3 <= self.params.replan_budget_ms
                    || time_s - t >= self.params.throttled_replan_interval_s
            }
        }
    }

    /// One tick: the bead at `position_um`, the obstacles (evaluated at `time_s`), the time.
    /// Errors only for bad input (non-finite position or time, invalid obstacles, a bead outside
    /// the planning grid when a plan is needed); "no path" is a status, not an error.
    pub fn update(
        &mut self,
        position_um: RigPointUm,
        obstacles: &[Obstacle],
        time_s: f64,
    ) -> Result<PlanStep, PlanError> {
        if !(position_um.x.is_finite() && position_um.y.is_finite()) {
            return Err(PlanError::NotFinite {
                what: "position",
                x_um: position_um.x,
                y_um: position_um.y,
            });
        }
        if !time_s.is_finite() {
            return Err(PlanError::TimeNotFinite { time_s });
        }
        validate_obstacles(obstacles, &self.planner.limits())?;
        self.circles.clear();
        self.circles.extend(obstacles.iter().map(|o| o.at(time_s)));
        let idle = |status| PlanStep {
            request: nalgebra::Vector2::zeros(),
            target_um: None,
            waypoint_index: None,
            status,
            replanned: false,
            local_minimum: false,
            stuck: false,
            escaping: false,
            inside_obstacle: false,
        };
        let Some(goal) = self.goal else {
            return Ok(idle(StepStatus::NoGoal));
        };
        if (goal - position_um).norm() <= self.params.arrival_radius_um {
            self.stuck.reset();
            let mut step = idle(StepStatus::Arrived);
            step.target_um = Some(goal);
            step.escaping = self.escaping;
            return Ok(step);
        }
        let stuck = self.stuck.update(position_um, time_s);
        if stuck {
            self.stuck.reset();
            self.force_replan = true;
            if self.params.mode == PlannerMode::Potential {
                self.escaping = true;
            }
        }
        let use_astar = self.params.mode == PlannerMode::Combined || self.escaping;
        let mut replanned = false;
        let mut no_path = false;
        if use_astar {
            let needed = !self.has_plan || self.force_replan || self.obstacles_moved();
            if needed && self.replan_allowed(time_s) {
                self.planner.set_circles(&self.circles);
                let result =
                    self.planner
                        .plan_into(position_um, goal, self.options, &mut self.plan);
                self.last_plan_duration_s =
                    f64::from(self.plan.expanded) * self.params.replan_ns_per_node * 1e-9;
                self.last_plan_time_s = Some(time_s);
                self.planned.clone_from(&self.circles);
                self.force_replan = false;
                replanned = true;
                match result {
                    Ok(()) => {
                        self.has_plan = true;
                        self.next = 0;
                    }
                    Err(
                        PlanError::Unreachable { .. }
                        | PlanError::GoalInsideObstacle { .. }
                        | PlanError::NoFreeCell,
                    ) => {
                        self.has_plan = false;
                        no_path = true;
                    }
                    Err(e) => {
                        self.has_plan = false;
                        return Err(e);
                    }
                }
            } else if !self.has_plan {
                no_path = true;
            }
        }
        let (target, index) = if use_astar && self.has_plan {
            let wps = &self.plan.waypoints_um;
            let last = wps.len().saturating_sub(1);
            while self.next < last
                && (wps[self.next] - position_um).norm() <= self.params.switch_radius_um
            {
                self.next += 1;
            }
            // Thesis III-C: a sub-target inside an obstacle gives way to the first one outside.
            let mut k = self.next;
            while k < last && self.circles.iter().any(|c| c.contains(wps[k])) {
                k += 1;
            }
            (if k >= last { goal } else { wps[k] }, Some(k))
        } else {
            (goal, None)
        };
        let field = self.field.evaluate(position_um, target, &self.circles);
        Ok(PlanStep {
            request: field.request,
            target_um: Some(target),
            waypoint_index: index,
            status: if no_path {
                StepStatus::NoPath
            } else {
                StepStatus::Following
            },
            replanned,
            local_minimum: field.in_equilibrium,
            stuck,
            escaping: self.escaping,
            inside_obstacle: field.inside_obstacle,
        })
    }
}
