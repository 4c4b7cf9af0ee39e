//! Mode jog in the loop: the operator's velocity demand checked against its bounds, accepted
//! with an expiry on the loop's clock, and shown in telemetry (`control::jog` has the demand
//! and the reach; the step acts on it in `Steering::decide`).

use nalgebra::Vector2;

use super::commands::{CommandError, JogAnswer};
use super::loop_core::{pair, LoopCore};
use super::telemetry::JogInfo;
use crate::control::{JogDemand, Mode};

impl LoopCore {
    /// A jog demand of `velocity_um_s` through the water. Refused, naming what is wrong, when it
    /// is not finite, faster than `loop.jog_max_speed_um_s`, or faster than the coils can move
    /// the bead in its direction where it is now; refused as well when the loop may not drive
    /// (a latched fault, a calibration) or the bead is not tracked. A non-zero demand switches
    /// to mode jog; a zero one (the stick released) in another mode changes nothing.
    pub fn jog(&mut self, velocity_um_s: Vector2<f64>) -> Result<JogAnswer, CommandError> {
        let field = "velocity_um_s";
        if !(velocity_um_s.x.is_finite() && velocity_um_s.y.is_finite()) {
            return Err(CommandError::invalid(field, "must be finite numbers"));
        }
        let speed = velocity_um_s.norm();
        let most = self.config.control_loop.jog_max_speed_um_s;
        // A component beyond the limit is a value out of its documented range (422); a vector
        // of components within it but longer than the limit, or beyond the coils' reach where
        // the bead is, depends on the pair and on the rig's state: 409, naming the field.
        if velocity_um_s.x.abs() > most || velocity_um_s.y.abs() > most {
            return Err(CommandError::invalid(
                field,
                format!(
                    "{speed:.1} um/s is faster than the jog limit of {most} um/s (loop.jog_max_speed_um_s)"
                ),
            ));
        }
        if speed > most {
            return Err(CommandError::conflict(format!(
                "velocity_um_s: {speed:.1} um/s is faster than the jog limit of {most} um/s (loop.jog_max_speed_um_s)"
            )));
        }
        let timeout_s = self.config.control_loop.jog_timeout_s;
        let answer = |core: &LoopCore, started, reach_um_s| JogAnswer {
            revision: core.revisions.mode,
            started,
            velocity_um_s: pair(velocity_um_s),
            reach_um_s,
            expires_in_s: timeout_s,
        };
        let demand = JogDemand {
            velocity_um_s,
            until_s: self.timer.time_s + timeout_s,
        };
        if speed == 0.0 {
            if self.mode == Mode::Jog {
                self.steering.set_jog(Some(demand));
            }
            return Ok(answer(self, false, None));
        }
        self.may_drive()?;
        let at = self.position_um().ok_or_else(|| {
            CommandError::conflict("the bead is not tracked: select a particle first")
        })?;
        let reach = self.steering.reach_um_s(at, velocity_um_s);
        if speed > reach {
            let d = velocity_um_s / speed;
            return Err(CommandError::conflict(format!(
                "velocity_um_s: {speed:.1} um/s along ({:.2}, {:.2}) is more than the {reach:.1} um/s the coils can give the bead at ({:.0}, {:.0}) um in that direction (the force-authority map, coils.max_current_a)",
                d.x, d.y, at.x, at.y
            )));
        }
        let started = self.mode != Mode::Jog;
        if started {
            self.steering.reset_allocator();
            self.change_mode(Mode::Jog);
        }
        self.steering.set_jog(Some(demand));
        Ok(answer(self, started, Some(reach)))
    }

    /// Enter mode jog with no demand yet (`PUT mode {"mode": "jog"}`): the coils stay at zero
    /// until the first jog.
    pub(super) fn arm_jog(&mut self) {
        self.steering.set_jog(None);
    }

    /// The jog part of the telemetry: the bounds always (the page scales its stick by them),
    /// the demand in force in mode jog.
    pub(super) fn jog_info(&self) -> JogInfo {
        let c = &self.config.control_loop;
        let jog = self.steering.jog().filter(|_| self.mode == Mode::Jog);
        let now = self.timer.time_s;
        JogInfo {
            max_speed_um_s: c.jog_max_speed_um_s,
            timeout_s: c.jog_timeout_s,
            velocity_um_s: jog.map(|j| pair(j.velocity_at(now))),
            expires_in_s: jog
                .filter(|j| j.velocity_um_s != Vector2::zeros())
                .map(|j| (j.until_s - now).max(0.0)),
        }
    }
}
