//! The best controller: what the thesis lacked, used.
//!
//! The bead is overdamped (velocity time constant ~1 ms), so its velocity follows the force
//! almost at once: the right command is a *velocity through the water*, and the only things
//! that limit tracking are the force available in each direction, the water's drift, and the
//! loop's reaction time. This controller therefore:
//!
//! - **feeds forward along the segment**: the velocity is `v_along t + v_cross n`, with
//!   `v_along` the largest speed the coils can give here in the resulting direction (the
//!   allocator's largest-force query, through [`ForceReach`]) times a margin, so the path is run
//!   as fast as the force allows;
//! - **feeds back across it**: `v_cross = -k e - k_i int(e)`, clamped, with e the signed
//!   cross-track error;
//! - **cancels the drift**: the estimator's drift (the velocity the force does not explain) is
//!   subtracted, so the bead moves at the planned velocity over ground;
//! - **plans corner speeds**: the bead keeps going for about one reaction time (loop period plus
//!   camera latency) after a corner before the new direction acts, overshooting by
//!   `v t_r sin(turn)`. The speed is capped at `overshoot / (t_r sin(turn))` at the corner and
//!   may rise by 1/t_r per um of distance before it, so the bead slows in time;
//! - **holds points** with a PI law on the position, saturated at the available speed, with
//!   the integrator frozen while saturated (no windup).
//!
//! - **schedules its cruise speed** when given one ([`Controller::set_speed_caps`]): a cap per
//!   segment, normally from the force-authority map (`crate::authority::speed_schedule`: the
//!   slowest reachable speed along the segment's direction, times a margin), so it never plans
//!   for more than physics gives anywhere on the segment, not only where the bead is now.
//!
//! - **schedules its gains by the rate and the delay** (issue 26, item 5): when the loop tells
//!   it the actuation delay ([`Controller::set_actuation_delay`]), the hold's and the
//!   cross-track's proportional gains are at most `delay_gain_factor / (delay + dt/2)` and the
//!   integral gains scale with the square ([`super::rate_schedule`]), so a gain or delay error
//!   of tens of percent cannot make the position loop ring through the delay at 10 or 30 Hz.
//!
//! At the end of an open path it holds the last waypoint.

use nalgebra::Vector2;
use serde::{Deserialize, Serialize};

use super::controller::{ControlInput, ControlOutput, Controller, Demand, ForceReach, Goal};
use super::path::SegmentFrame;

/// Gains and settings of the path follower.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FollowerParams {
    /// Largest speed asked for along a path [um/s]. Default 5000: the coils set the limit.
    pub cruise_um_s: f64,
    /// Share of the largest available speed that is planned for. Default 1: the cross-track
    /// correction and the drift cancelling are served first and the speed along the path is
    /// what the force has left, so holding more back only slows the bead (issue 15, harder
    /// twin, circle: 0.9 ran at 0.89 of the plant's limit, 1.0 at 0.99, with the same 0.3 um
    /// RMS cross-track).
    pub speed_margin: f64,
    /// Cross-track feedback gain [1/s]. Default 15.
    pub cross_gain_per_s: f64,
    /// Cross-track integral gain [1/s^2]. Default 30.
    pub cross_ki_per_s2: f64,
    /// Largest cross-track correction speed [um/s]. Default 300.
    pub cross_max_um_s: f64,
    /// Position gain when holding a point [1/s]. Default 15.
    pub hold_gain_per_s: f64,
    /// Integral gain when holding [1/s^2]. Default 20.
    pub hold_ki_per_s2: f64,
    /// Reaction time at corners: loop period plus camera latency [s]. Default 0.02.
    pub reaction_s: f64,
    /// Overshoot planned for at a corner [um]. Default 4.
    pub corner_overshoot_um: f64,
    /// Subtract the estimated drift. Default true.
    pub drift_compensation: bool,
    /// A held point counts as reached within this distance [um]. Default 3.
    pub arrive_um: f64,
    /// The position gains (hold, cross-track) are at most this over the delay the loop closes
    /// through (the actuation delay plus half the frame interval; `super::rate_schedule`), the
    /// integral gains scaled with the square. Default 0.75: with the estimator's
    /// `drift_bandwidth_factor` 0.25, stable for force gains 0.6..1.4 and the delay told
    /// 0.7..1.3x (`tests/rate_schedule.rs`); on the harder twin it allows 37 /s at 100 Hz
    /// (the gains stay), 13.6 /s at 30 Hz, 4.8 /s at 10 Hz. 0: off.
    pub delay_gain_factor: f64,
}

impl FollowerParams {
    /// Every setting within its range in [`super::gain_spec::FOLLOWER`].
    pub fn validate(&self) -> Result<(), super::controller::ParamError> {
        super::gain_spec::check_all(super::gain_spec::FOLLOWER, self)
    }
}

#[derive(Clone, Debug, Default)]
pub struct PathFollower {
    pub params: FollowerParams,
    goal: Goal,
    segment: usize,
    cross_integral: f64,
    hold_integral: Vector2<f64>,
    holding_end: bool,
    /// Cruise cap per segment of the path [um/s]; empty: none.
    speed_caps: Vec<f64>,
    /// The actuation delay the loop told (`None`: not told, no gain schedule) [s].
    actuation_delay_s: Option<f64>,
}

impl PathFollower {
    pub fn new(params: FollowerParams) -> Self {
        PathFollower {
            params,
            ..Default::default()
        }
    }

    /// The cap of segment `k`, or infinity.
    fn segment_cap(&self, k: usize) -> f64 {
        match self.speed_caps.len() {
            0 => f64::INFINITY,
            n => self.speed_caps[k % n].max(0.0),
        }
    }
}

impl Default for FollowerParams {
    fn default() -> Self {
        FollowerParams {
            cruise_um_s: 5000.0,
            speed_margin: 1.0,
            cross_gain_per_s: 15.0,
            cross_ki_per_s2: 30.0,
            cross_max_um_s: 300.0,
            hold_gain_per_s: 15.0,
            hold_ki_per_s2: 20.0,
            reaction_s: 0.02,
            corner_overshoot_um: 4.0,
            drift_compensation: true,
            arrive_um: 3.0,
            delay_gain_factor: 0.75,
        }
    }
}

/// The largest v such that |v t + c| <= limit, or 0.
fn largest_along(t: Vector2<f64>, c: Vector2<f64>, limit: f64) -> f64 {
    let tc = t.dot(&c);
    let disc = tc * tc - c.norm_squared() + limit * limit;
    if disc < 0.0 {
        0.0
    } else {
        (-tc + disc.sqrt()).max(0.0)
    }
}

impl PathFollower {
    /// `(kp, ki)` after the rate schedule for a tick of `dt_s` (module doc).
    fn scheduled(&self, kp: f64, ki: f64, dt_s: f64) -> (f64, f64) {
        let Some(delay) = self.actuation_delay_s else {
            return (kp, ki);
        };
        let scale =
            super::rate_schedule::gain_scale(kp, self.params.delay_gain_factor, delay, dt_s);
        (kp * scale, ki * scale * scale)
    }

    fn drift(&self, input: &ControlInput) -> Vector2<f64> {
        if self.params.drift_compensation {
            input.drift_um_s
        } else {
            Vector2::zeros()
        }
    }

    /// Hold `target`: PI on the position, saturated at the available speed.
    fn hold(
        &mut self,
        input: &mut ControlInput,
        target: Vector2<f64>,
        segment: Option<usize>,
    ) -> ControlOutput {
        let e = target - input.position_um;
        let drift = self.drift(input);
        let (kp, ki) = self.scheduled(
            self.params.hold_gain_per_s,
            self.params.hold_ki_per_s2,
            input.dt_s,
        );
        let mut v = e * kp + self.hold_integral * ki;
        let through_water = v - drift;
        let limit = self.params.speed_margin * input.reach.max_speed_um_s(through_water);
        let saturated = through_water.norm() > limit;
        if saturated {
            // Keep the direction over ground as far as the force allows.
            let dir = if v.norm() > 0.0 {
                v / v.norm()
            } else {
                Vector2::zeros()
            };
            v = dir * largest_along(dir, -drift, limit);
        } else {
            self.hold_integral += e * input.dt_s;
        }
        ControlOutput {
            demand: Demand::Velocity {
                through_water_um_s: v - drift,
            },
            setpoint_um: Some(target),
            segment,
            cross_track_um: None,
            finished: e.norm() <= self.params.arrive_um,
        }
    }

    /// Speed allowed at distance `to_corner` before a corner turning by `turn` [rad].
    fn corner_speed(&self, turn: f64, to_corner: f64) -> f64 {
        let s = turn.abs().min(std::f64::consts::FRAC_PI_2).sin();
        let at_corner = if s < 1e-6 {
            f64::INFINITY
        } else {
            self.params.corner_overshoot_um / (self.params.reaction_s * s)
        };
        at_corner + to_corner.max(0.0) / self.params.reaction_s
    }

    fn follow(
        &mut self,
        input: &mut ControlInput,
        frame: SegmentFrame,
        turn: Option<f64>,
    ) -> ControlOutput {
        let e = frame.cross_track_um;
        let (kp, ki) = self.scheduled(
            self.params.cross_gain_per_s,
            self.params.cross_ki_per_s2,
            input.dt_s,
        );
        let v_cross = (-kp * e - ki * self.cross_integral)
            .clamp(-self.params.cross_max_um_s, self.params.cross_max_um_s);
        let to_corner = (1.0 - frame.progress) * frame.length_um;
        let speed_cap = match turn {
            Some(turn) => self.corner_speed(turn, to_corner),
            // End of an open path: come in to the last waypoint as the hold law would.
            None => {
                let (kp, _) = self.scheduled(self.params.hold_gain_per_s, 0.0, input.dt_s);
                kp * to_corner.max(0.0)
            }
        }
        .min(self.params.cruise_um_s)
        .min(self.segment_cap(self.segment));
        let drift = self.drift(input);
        let c = frame.normal * v_cross - drift;
        // The available speed depends on the direction, which depends on the speed: iterate.
        let mut v_along = speed_cap;
        let mut saturated = false;
        for _ in 0..3 {
            let w = frame.tangent * v_along + c;
            let limit = self.params.speed_margin * input.reach.max_speed_um_s(w);
            if w.norm() <= limit * (1.0 + 1e-9) {
                break;
            }
            saturated = true;
            v_along = largest_along(frame.tangent, c, limit).min(speed_cap);
        }
        if !saturated || v_along > 0.0 {
            self.cross_integral += e * input.dt_s;
        }
        ControlOutput {
            demand: Demand::Velocity {
                through_water_um_s: frame.tangent * v_along + c,
            },
            setpoint_um: Some(frame.foot()),
            segment: Some(self.segment),
            cross_track_um: Some(e),
            finished: false,
        }
    }
}

impl Controller for PathFollower {
    fn name(&self) -> &'static str {
        "follower"
    }

    fn set_goal(&mut self, goal: Goal) {
        self.goal = goal;
        self.speed_caps.clear();
        self.reset();
    }

    /// Segment k runs from waypoint k to k + 1; a new goal clears the caps.
    fn set_speed_caps(&mut self, caps_um_s: Vec<f64>) {
        self.speed_caps = caps_um_s;
    }

    fn set_actuation_delay(&mut self, delay_s: Option<f64>) {
        self.actuation_delay_s = delay_s;
    }

    fn goal(&self) -> &Goal {
        &self.goal
    }

    fn update(&mut self, input: &mut ControlInput) -> ControlOutput {
        let path = match &self.goal {
            Goal::Idle => return ControlOutput::off(),
            Goal::Hold { target_um } => {
                let target = *target_um;
                return self.hold(input, target, None);
            }
            Goal::Follow { path } => path.clone(),
        };
        let count = path.segment_count();
        if count == 0 {
            return match path.waypoints_um.first() {
                Some(&only) => self.hold(input, only, None),
                None => ControlOutput::off(),
            };
        }
        let p = input.position_um;
        if self.holding_end {
            let last = *path.waypoints_um.last().unwrap_or(&p);
            return self.hold(input, last, Some(count - 1));
        }
        let mut frame = match path.frame(self.segment, p) {
            Some(f) => f,
            None => return ControlOutput::off(),
        };
        let mut switches = 0;
        while frame.progress >= 1.0 && switches < 4 {
            match path.frame(self.segment + 1, p) {
                Some(next) => {
                    self.segment += 1;
                    self.cross_integral = 0.0;
                    frame = next;
                    switches += 1;
                }
                None => {
                    self.holding_end = true;
                    let last = frame.to;
                    return self.hold(input, last, Some(self.segment));
                }
            }
        }
        let turn = path
            .frame(self.segment + 1, p)
            .map(|next| super::controller::wrap_angle(next.heading_rad - frame.heading_rad));
        let mut out = self.follow(input, frame, turn);
        out.segment = Some(self.segment % count);
        out
    }

    fn reset(&mut self) {
        self.segment = 0;
        self.cross_integral = 0.0;
        self.hold_integral = Vector2::zeros();
        self.holding_end = false;
    }
}

/// A reach that is the same in every direction, for tests and for a first tick without a map.
pub struct UniformReach(pub f64);

impl ForceReach for UniformReach {
    fn max_speed_um_s(&mut self, _direction: Vector2<f64>) -> f64 {
        self.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn largest_along_solves_the_circle() {
        let t = Vector2::new(1.0, 0.0);
        let c = Vector2::new(0.0, 30.0);
        let v = largest_along(t, c, 50.0);
        assert!(((t * v + c).norm() - 50.0).abs() < 1e-9);
        assert_eq!(largest_along(t, Vector2::new(0.0, 80.0), 50.0), 0.0);
    }

    #[test]
    fn corner_speed_rises_away_from_the_corner() {
        let f = PathFollower::default();
        let at = f.corner_speed(std::f64::consts::FRAC_PI_2, 0.0);
        assert!(
            (at - 200.0).abs() < 1e-9,
            "4 um / 20 ms = 200 um/s at a right angle"
        );
        assert!(f.corner_speed(std::f64::consts::FRAC_PI_2, 10.0) > at);
        assert!(f.corner_speed(0.0, 0.0).is_infinite());
    }
}
