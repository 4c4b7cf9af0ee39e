//! The steering step: from the state estimate of the steered bead, the drive mode and the time to
//! the four coil currents of this tick. The server's loop and the experiment suite's ideal loop
//! call the same [`Steering::step`], so what the suite measures is what the dashboard runs.
//!
//! The step is pure: time is an argument (`time_s`, `dt_s`), nothing here reads a clock, sleeps
//! or does I/O; the same inputs in the same order give the same currents, bit for bit.
//!
//! One step: the force map at the bead (PHYSICS.md: F = (m . grad) B, linear in the coil-pair
//! products), then either the controller (hold, follow) or the combined planner of thesis
//! Part II III-A/C (potential, combined) for the demand, then the allocator for the currents.

use nalgebra::Vector2;
use serde::{Deserialize, Serialize};

use super::actuation::{actuate_with_gain, MapReach};
use super::allocator::{Allocation, Allocator};
use super::controller::{ControlInput, ControlOutput, Controller, Demand, Goal};
use super::force_map::ForceMap;
use super::jog::JogDemand;
use super::optimal_allocator::OptimalAllocator;
use crate::physics::ForceModel;
use crate::planning::{CombinedPlanner, Obstacle, PlanError, PlanStep, StepStatus};

/// How the loop drives the bead.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum Mode {
    /// Coils off.
    #[default]
    Idle,
    /// Go to the target and hold it (the controller).
    Hold,
    /// Follow the waypoints (the controller).
    Follow,
    /// The potential field towards the target (thesis Part II III-A).
    Potential,
    /// A* waypoints as sub-targets of the potential field (thesis Part II III-C).
    Combined,
    /// By hand: the velocity the operator's stick asks for, while it is refreshed
    /// ([`super::jog`]).
    Jog,
}

impl Mode {
    pub fn drives(self) -> bool {
        self != Mode::Idle
    }
}

/// What the step knows of the steered bead, in the rig frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BeadState {
    /// Position [um].
    pub position_um: Vector2<f64>,
    /// Velocity over ground [um/s].
    pub velocity_um_s: Vector2<f64>,
    /// Velocity the force model does not explain: the water's drift [um/s].
    pub drift_um_s: Vector2<f64>,
}

/// The inputs of one step.
#[derive(Clone, Copy, Debug)]
pub struct SteeringInput<'a> {
    /// The bead's state, `None` while it is not tracked (never drive blind).
    pub bead: Option<BeadState>,
    pub mode: Mode,
    /// False while a fault is latched: the map is still evaluated, the demand is off.
    pub enabled: bool,
    /// Virtual obstacles, evaluated at `time_s` by the planner.
    pub obstacles: &'a [Obstacle],
    /// Time of the frame this step acts on [s].
    pub time_s: f64,
    /// Time since the previous step [s].
    pub dt_s: f64,
}

/// What one step produced.
#[derive(Clone, Debug)]
pub struct SteeringStep {
    /// The controller's (or planner's) answer: demand, setpoint, segment, cross-track.
    pub output: ControlOutput,
    /// The currents to apply and the force they give.
    pub allocation: Allocation,
    /// The planner's step in potential and combined modes.
    pub plan_step: Option<PlanStep>,
    /// The planner refused this tick (bad input); the demand is off.
    pub planner_error: Option<PlanError>,
}

/// The first half of a step, before allocation.
#[derive(Clone, Debug)]
pub struct Decision {
    pub output: ControlOutput,
    /// The force map at the bead (`None` while it is not tracked).
    pub map: Option<ForceMap>,
    pub plan_step: Option<PlanStep>,
    pub planner_error: Option<PlanError>,
}

/// The controller, the allocator and the planner of one loop, with the force model they act on.
pub struct Steering {
    model: ForceModel,
    max_current_a: f64,
    controller: Box<dyn Controller>,
    allocator: Box<dyn Allocator>,
    /// The largest-force queries of the controllers: always the optimal allocator's physics,
    /// whichever allocator drives the coils.
    reach: OptimalAllocator,
    planner: CombinedPlanner,
    /// The operator's jog demand (mode jog); `None` until one is given.
    jog: Option<JogDemand>,
    /// The identified force gain the allocation divides by (issue 26); `None`: the model.
    force_gain: Option<nalgebra::Matrix2<f64>>,
    /// The identified gain's scalar the reach is scaled by; `None`: the model's reach.
    speed_scale: Option<f64>,
    /// The actuation delay told to every controller (the rate schedule); `None`: not known.
    actuation_delay_s: Option<f64>,
    /// Currents that replace the controller's demand in modes hold and follow while set: the
    /// field self-calibration's excitation ([`super::field_excitation`]), through the same
    /// limits and faults as any demand.
    excitation: Option<crate::physics::Currents>,
}

impl Steering {
    pub fn new(
        model: ForceModel,
        max_current_a: f64,
        controller: Box<dyn Controller>,
        allocator: Box<dyn Allocator>,
        planner: CombinedPlanner,
    ) -> Self {
        Steering {
            model,
            max_current_a,
            controller,
            allocator,
            reach: OptimalAllocator::default(),
            planner,
            jog: None,
            force_gain: None,
            speed_scale: None,
            actuation_delay_s: None,
            excitation: None,
        }
    }

    /// The actuation delay the loop closes through (identified, else configured) [s]: the
    /// controller schedules its gains by it and the frame interval
    /// ([`super::rate_schedule`]); `None`: no schedule.
    pub fn set_actuation_delay(&mut self, delay_s: Option<f64>) {
        self.actuation_delay_s = delay_s;
        self.controller.set_actuation_delay(delay_s);
    }

    /// Apply these currents instead of the controller's demand in modes hold and follow
    /// (`None`: the controller again). The controller is not updated meanwhile.
    pub fn set_excitation(&mut self, currents: Option<crate::physics::Currents>) {
        self.excitation = currents;
    }

    pub fn excitation(&self) -> Option<crate::physics::Currents> {
        self.excitation
    }

    /// Allocate through the identified force gain `M` (the bead's velocity over the model's),
    /// or through the model as it is (`None`).
    pub fn set_force_gain(&mut self, gain: Option<nalgebra::Matrix2<f64>>) {
        self.force_gain = gain;
    }

    /// Scale every reach (the follower's, the jog's) by the identified gain, or not (`None`).
    pub fn set_speed_scale(&mut self, scale: Option<f64>) {
        self.speed_scale = scale;
    }

    pub fn model(&self) -> &ForceModel {
        &self.model
    }

    pub fn controller(&self) -> &dyn Controller {
        self.controller.as_ref()
    }

    pub fn planner(&self) -> &CombinedPlanner {
        &self.planner
    }

    /// The controller's goal (hold a point, follow a path).
    pub fn set_goal(&mut self, goal: Goal) {
        self.controller.set_goal(goal);
    }

    /// Cap the controller's cruise speed per segment of its path [um/s].
    pub fn set_speed_caps(&mut self, caps_um_s: Vec<f64>) {
        self.controller.set_speed_caps(caps_um_s);
    }

    /// The potential/combined planner's goal.
    pub fn set_planner_goal(&mut self, goal_um: Vector2<f64>) -> Result<(), PlanError> {
        self.planner.set_goal(goal_um)
    }

    /// A new controller; it takes over the old one's goal.
    pub fn replace_controller(&mut self, mut controller: Box<dyn Controller>) {
        controller.set_goal(self.controller.goal().clone());
        controller.set_actuation_delay(self.actuation_delay_s);
        self.controller = controller;
    }

    pub fn replace_allocator(&mut self, allocator: Box<dyn Allocator>) {
        self.allocator = allocator;
    }

    pub fn replace_planner(&mut self, planner: CombinedPlanner) {
        self.planner = planner;
    }

    /// The jog demand mode jog acts on (`None`: nothing, the coils stay at zero).
    pub fn set_jog(&mut self, jog: Option<JogDemand>) {
        self.jog = jog;
    }

    pub fn jog(&self) -> Option<JogDemand> {
        self.jog
    }

    /// The largest speed through the water the coils give the bead at `at_um` exactly along
    /// `direction` [um/s] (the force-authority map's query at that point).
    pub fn reach_um_s(&mut self, at_um: Vector2<f64>, direction: Vector2<f64>) -> f64 {
        let speed = super::jog::reach_um_s(
            &self.model,
            &mut self.reach,
            at_um,
            direction,
            self.max_current_a,
        );
        match self.speed_scale {
            None => speed,
            Some(g) => speed * g,
        }
    }

    /// Forget the allocator's warm start (a new mode, a new bead).
    pub fn reset_allocator(&mut self) {
        self.allocator.reset();
    }

    /// One step; see the module doc.
    pub fn step(&mut self, input: SteeringInput) -> SteeringStep {
        let decision = self.decide(input);
        self.allocate(decision)
    }

    /// The first half of a step: the demand of the controller or the planner, and the force
    /// map it is allocated on (`None` without a bead).
    pub fn decide(&mut self, input: SteeringInput) -> Decision {
        let mut decision = Decision {
            output: ControlOutput::off(),
            map: None,
            plan_step: None,
            planner_error: None,
        };
        let Some(bead) = input.bead else {
            return decision;
        };
        let map = ForceMap::at(&self.model, bead.position_um, self.max_current_a);
        if input.enabled && input.mode.drives() {
            match input.mode {
                Mode::Hold | Mode::Follow if self.excitation.is_some() => {
                    let currents = self.excitation.unwrap_or(crate::physics::Currents::ZERO);
                    decision.output = ControlOutput {
                        demand: Demand::Currents {
                            currents_a: currents.0,
                        },
                        ..ControlOutput::off()
                    };
                }
                Mode::Hold | Mode::Follow => {
                    let mut reach = MapReach {
                        map: &map,
                        solver: &mut self.reach,
                        speed_scale: self.speed_scale,
                    };
                    let mut control = ControlInput {
                        time_s: input.time_s,
                        dt_s: input.dt_s,
                        position_um: bead.position_um,
                        velocity_um_s: bead.velocity_um_s,
                        drift_um_s: bead.drift_um_s,
                        reach: &mut reach,
                    };
                    decision.output = self.controller.update(&mut control);
                }
                Mode::Potential | Mode::Combined => {
                    match self
                        .planner
                        .update(bead.position_um, input.obstacles, input.time_s)
                    {
                        Ok(plan) => {
                            decision.output = planner_output(&plan);
                            decision.plan_step = Some(plan);
                        }
                        Err(e) => decision.planner_error = Some(e),
                    }
                }
                Mode::Jog => {
                    if let Some(jog) = self.jog {
                        decision.output = jog.output_at(input.time_s);
                    }
                }
                Mode::Idle => {}
            }
        }
        decision.map = Some(map);
        decision
    }

    /// The second half of a step: the currents for the decided demand.
    pub fn allocate(&mut self, decision: Decision) -> SteeringStep {
        let allocation = match &decision.map {
            Some(map) => actuate_with_gain(
                &decision.output.demand,
                map,
                self.allocator.as_mut(),
                self.force_gain,
            ),
            None => Allocation::zero(),
        };
        SteeringStep {
            output: decision.output,
            allocation,
            plan_step: decision.plan_step,
            planner_error: decision.planner_error,
        }
    }
}

/// A planner step as a controller's output: the request's direction at its fraction of the
/// largest force (thesis Part II III-A: the field gives the direction, the rig the strength).
fn planner_output(plan: &PlanStep) -> ControlOutput {
    let n = plan.request.norm();
    let demand = if n > 0.0 {
        Demand::Direction {
            direction: plan.request / n,
            fraction: n.min(1.0),
        }
    } else {
        Demand::Off
    };
    ControlOutput {
        demand,
        setpoint_um: plan.target_um,
        segment: plan.waypoint_index,
        cross_track_um: None,
        finished: plan.status == StepStatus::Arrived,
    }
}
