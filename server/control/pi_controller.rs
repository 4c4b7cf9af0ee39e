//! Thesis Part I: a PI controller per axis on the position error, with waypoint switching.
//!
//! Velocity demand v = Kp e + Ki int(e) dt per axis, e = setpoint - position [um]; with the axis
//! allocator each axis then drives the one coil on its side, as the thesis did. A path is run as
//! a sequence of setpoints: the next one is given when the bead is within `switch_radius_um` of
//! the current one (thesis: 10 px, about 23 um). The thesis's gains were in its own units (its
//! Kp = 13, Ki = 0.5 for the step) and cannot be carried over; the defaults here give its
//! behaviour on the twin: a saturated approach and integral overshoot. The integral has no
//! anti-windup, as in the thesis (`anti_windup` switches it on). With one coil per axis, both
//! positive, the two active coils weaken each other (PHYSICS.md: 0.71 of one coil's force), so
//! near the target the force is small and a wound-up integral takes long to unwind; larger Ki
//! makes that worse on the twin.

use nalgebra::Vector2;
use serde::{Deserialize, Serialize};

use super::controller::{ControlInput, ControlOutput, Controller, Demand, Goal};

/// Gains and settings of the PI controller.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PiParams {
    /// Proportional gain [1/s]. Default 20.
    pub kp_per_s: f64,
    /// Integral gain [1/s^2]. Default 0.05.
    pub ki_per_s2: f64,
    /// Distance at which the next waypoint is given [um]. Default 23.4 (10 px).
    pub switch_radius_um: f64,
    /// Stop integrating while the demand exceeds `saturation_um_s`. Default false (thesis).
    pub anti_windup: bool,
    /// Speed beyond which the integral freezes when `anti_windup` is on [um/s]. Default 190.
    pub saturation_um_s: f64,
}

impl Default for PiParams {
    fn default() -> Self {
        PiParams {
            kp_per_s: 20.0,
            ki_per_s2: 0.05,
            switch_radius_um: 23.4,
            anti_windup: false,
            saturation_um_s: 190.0,
        }
    }
}

impl PiParams {
    /// Every setting within its range in [`super::gain_spec::PI`].
    pub fn validate(&self) -> Result<(), super::controller::ParamError> {
        super::gain_spec::check_all(super::gain_spec::PI, self)
    }
}

#[derive(Clone, Debug, Default)]
pub struct PiController {
    pub params: PiParams,
    goal: Goal,
    waypoint: usize,
    integral: Vector2<f64>,
}

impl PiController {
    pub fn new(params: PiParams) -> Self {
        PiController {
            params,
            ..Default::default()
        }
    }
}

impl Controller for PiController {
    fn name(&self) -> &'static str {
        "pi"
    }

    fn set_goal(&mut self, goal: Goal) {
        self.goal = goal;
        self.reset();
    }

    fn goal(&self) -> &Goal {
        &self.goal
    }

    fn update(&mut self, input: &mut ControlInput) -> ControlOutput {
        let p = input.position_um;
        let Some((setpoint, finished)) =
            self.goal
                .waypoint_setpoint(&mut self.waypoint, p, self.params.switch_radius_um)
        else {
            return ControlOutput::off();
        };
        let e = setpoint - p;
        let v = e * self.params.kp_per_s + self.integral * self.params.ki_per_s2;
        if !(self.params.anti_windup && v.norm() > self.params.saturation_um_s) {
            self.integral += e * input.dt_s;
        }
        ControlOutput {
            demand: Demand::Velocity {
                through_water_um_s: v,
            },
            setpoint_um: Some(setpoint),
            segment: matches!(self.goal, Goal::Follow { .. }).then_some(self.waypoint),
            cross_track_um: None,
            finished,
        }
    }

    fn reset(&mut self) {
        self.waypoint = 0;
        self.integral = Vector2::zeros();
    }
}
