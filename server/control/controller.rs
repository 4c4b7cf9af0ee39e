//! The controller seam: what a controller sees each tick and what it asks for.
//!
//! Controllers are plain structs with an explicit dt, in the rig frame in micrometres. They do
//! not know about coils: they ask for a [`Demand`] and the loop turns it into currents through
//! the allocator. What they may know about the coils is the largest speed the force can give
//! in a direction, through [`ForceReach`].

use nalgebra::Vector2;
use serde::Serialize;

use super::path::Path;

/// What a controller asks the coils for.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, utoipa::ToSchema)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Demand {
    /// No force: currents to zero.
    Off,
    /// Move through the water at this velocity [um/s]: force = drag x velocity.
    Velocity {
        #[schema(value_type = [f64; 2])]
        through_water_um_s: Vector2<f64>,
    },
    /// The largest force along `direction` (a unit vector), scaled by `fraction` in [0, 1]
    /// (thesis Part II: "all available force").
    Direction {
        #[schema(value_type = [f64; 2])]
        direction: Vector2<f64>,
        fraction: f64,
    },
    /// These coil currents, `[+x, -x, +y, -y]` [A], with no allocation (thesis Part I: its PI
    /// set each axis's coil current itself, [`super::PiCurrentController`]).
    Currents { currents_a: [f64; 4] },
}

/// The largest speed the coils can give the bead through the water here.
pub trait ForceReach {
    /// Along `direction` (any length) [um/s].
    fn max_speed_um_s(&mut self, direction: Vector2<f64>) -> f64;
}

/// What the controller knows this tick.
pub struct ControlInput<'a> {
    /// Time of the measurement [s].
    pub time_s: f64,
    /// Time since the last tick [s].
    pub dt_s: f64,
    /// Estimated bead position [um].
    pub position_um: Vector2<f64>,
    /// Estimated bead velocity over ground [um/s].
    pub velocity_um_s: Vector2<f64>,
    /// Estimated water drift: the velocity the force does not explain [um/s]. Zero when the
    /// estimator does not provide it.
    pub drift_um_s: Vector2<f64>,
    pub reach: &'a mut dyn ForceReach,
}

/// What the controller answers.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct ControlOutput {
    pub demand: Demand,
    /// The point it steers to now: waypoint, target, or the foot on the path [um].
    pub setpoint_um: Option<Vector2<f64>>,
    /// Index of the segment being tracked.
    pub segment: Option<usize>,
    /// Signed cross-track error, positive left of the direction of travel [um].
    pub cross_track_um: Option<f64>,
    /// The goal is reached (open path ended, or target held).
    pub finished: bool,
}

impl ControlOutput {
    pub fn off() -> Self {
        ControlOutput {
            demand: Demand::Off,
            setpoint_um: None,
            segment: None,
            cross_track_um: None,
            finished: false,
        }
    }
}

/// What the controller is asked to do.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Goal {
    /// Nothing: demand off.
    #[default]
    Idle,
    /// Go to and hold a point [um].
    Hold { target_um: Vector2<f64> },
    /// Follow a path.
    Follow { path: Path },
}

impl Goal {
    /// The setpoint of a controller that steers at one waypoint at a time (thesis Part I: the
    /// next waypoint once within `switch_radius_um` of this one), and whether an open path is
    /// finished; `waypoint` is the controller's progress, moved on here. `None`: demand off
    /// (idle, or a path without waypoints).
    pub fn waypoint_setpoint(
        &self,
        waypoint: &mut usize,
        position_um: Vector2<f64>,
        switch_radius_um: f64,
    ) -> Option<(Vector2<f64>, bool)> {
        match self {
            Goal::Idle => None,
            Goal::Hold { target_um } => Some((*target_um, false)),
            Goal::Follow { path } => {
                let n = path.waypoints_um.len();
                if n == 0 {
                    return None;
                }
                let mut finished = false;
                if (path.waypoints_um[*waypoint % n] - position_um).norm() < switch_radius_um {
                    if path.closed || *waypoint + 1 < n {
                        *waypoint += 1;
                    } else {
                        finished = true;
                    }
                }
                Some((path.waypoints_um[*waypoint % n], finished))
            }
        }
    }
}

pub trait Controller: Send {
    fn name(&self) -> &'static str;

    /// Replace the goal; integrators and progress start again.
    fn set_goal(&mut self, goal: Goal);

    fn goal(&self) -> &Goal;

    fn update(&mut self, input: &mut ControlInput) -> ControlOutput;

    /// Forget internal state (integrators, progress), keep the goal.
    fn reset(&mut self);

    /// Cap the cruise speed segment by segment along the present path [um/s] (the speed
    /// schedule of the force-authority map); controllers without a cruise speed ignore it.
    fn set_speed_caps(&mut self, _caps_um_s: Vec<f64>) {}

    /// The actuation delay the loop closes through, the identified one or the configured
    /// (`None`: not known) [s]: controllers that schedule their gains by it
    /// ([`super::rate_schedule`]) use it, the others ignore it.
    fn set_actuation_delay(&mut self, _delay_s: Option<f64>) {}
}

/// Wrap an angle to (-pi, pi].
pub fn wrap_angle(a: f64) -> f64 {
    let t = std::f64::consts::TAU;
    let mut x = a % t;
    if x <= -std::f64::consts::PI {
        x += t;
    } else if x > std::f64::consts::PI {
        x -= t;
    }
    x
}

/// Unit vector at angle `a` [rad] counter-clockwise from +x.
pub fn heading(a: f64) -> Vector2<f64> {
    Vector2::new(a.cos(), a.sin())
}

/// Which controller, as named in config, API and CLI.
#[derive(
    Clone,
    Copy,
    Debug,
    Default,
    PartialEq,
    Eq,
    Hash,
    Serialize,
    serde::Deserialize,
    utoipa::ToSchema,
)]
#[serde(rename_all = "snake_case")]
pub enum ControllerKind {
    /// Thesis Part I: PI per axis.
    Pi,
    /// Thesis Part II: line tracking.
    Line,
    /// Ours: the path follower.
    #[default]
    Follower,
    /// Thesis Part I as built: PI per axis on the pixel error, its output the coil current in
    /// DAC counts.
    PiCurrent,
}

impl std::str::FromStr for ControllerKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "pi" => Ok(ControllerKind::Pi),
            "line" => Ok(ControllerKind::Line),
            "follower" => Ok(ControllerKind::Follower),
            "pi_current" => Ok(ControllerKind::PiCurrent),
            other => Err(format!(
                "unknown controller `{other}`: use pi, pi_current, line or follower"
            )),
        }
    }
}

pub use crate::params::ParamError;

/// `Err` naming `key` unless `v` is finite and within [lo, hi].
pub fn check_param(key: &str, v: f64, lo: f64, hi: f64) -> Result<(), ParamError> {
    crate::params::in_range(key, v, lo, hi)
}
