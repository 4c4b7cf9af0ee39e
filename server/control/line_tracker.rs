//! Thesis Part II section II: line tracking with a boundary, and waypoint switching.
//!
//! On segment W1 -> W2 with heading chi_f, signed cross-track error e (positive left of travel)
//! and progress s, the force points at chi_global = chi_f + chi_d (eq. 3) with all available
//! force, where (eq. 1-2, signs chosen so that chi_d turns back towards the line)
//!
//!   chi_d = -sign(e) (pi/2) min(1, |e| / b)^n - Ki int(e) dt.
//!
//! Beyond the boundary b all force returns the bead to the line (chi_d = -+pi/2). Switching to
//! the next segment (section II-B):
//!
//! - `Progress`: when s >= 1, where the segments meet;
//! - `Distance`: when the foot P' is within b of W2;
//! - `Smooth`: when the bead is inside the next segment's boundary and the current direction,
//!   expressed in the next segment's frame (eq. 4: chi_d,old + chi_f,old - chi_f,new), turns
//!   towards the next line at least as steeply as that segment's own law asks (eq. 5), so the
//!   force need not change direction at the switch. "Inside the next segment's boundary" is read
//!   as: within b of the next line and with the foot within b of W2. Without the second part,
//!   on gently turning paths (a circle of short segments) the line of a later segment passes
//!   within b of the bead long before its corner and the tracker would cut across. Falls back
//!   to s >= 1. At most one such switch per tick.
//!
//! At the end of an open path the demand goes off and the output says finished.

use std::f64::consts::FRAC_PI_2;

use serde::{Deserialize, Serialize};

use super::controller::{
    heading, wrap_angle, ControlInput, ControlOutput, Controller, Demand, Goal,
};
use super::path::SegmentFrame;

#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum SwitchRule {
    Progress,
    Distance,
    #[default]
    Smooth,
}

/// Settings of the line tracker.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LineParams {
    /// Boundary b [um]. Default 94 (thesis: 40 px).
    pub boundary_um: f64,
    /// Exponent n. Default 2 (thesis).
    pub exponent: f64,
    /// Integral gain Ki [rad/(um s)]. Default 0.0005.
    pub ki_rad_per_um_s: f64,
    /// Share of the largest force used (thesis: all of it). Default 1.
    pub force_fraction: f64,
    /// `progress` (s >= 1), `distance` (P' within b of W2) or `smooth` (default).
    pub switching: SwitchRule,
}

impl Default for LineParams {
    fn default() -> Self {
        LineParams {
            boundary_um: 94.0,
            exponent: 2.0,
            ki_rad_per_um_s: 0.0005,
            force_fraction: 1.0,
            switching: SwitchRule::Smooth,
        }
    }
}

impl LineParams {
    /// Every setting within its range in [`super::gain_spec::LINE`].
    pub fn validate(&self) -> Result<(), super::controller::ParamError> {
        super::gain_spec::check_all(super::gain_spec::LINE, self)
    }
}

#[derive(Clone, Debug, Default)]
pub struct LineTracker {
    pub params: LineParams,
    goal: Goal,
    segment: usize,
    integral_um_s: f64,
}

impl LineTracker {
    pub fn new(params: LineParams) -> Self {
        LineTracker {
            params,
            ..Default::default()
        }
    }

    /// chi_d without the integral term (eq. 1 / eq. 5).
    fn approach_angle(&self, e: f64) -> f64 {
        -e.signum()
            * FRAC_PI_2
            * (e.abs() / self.params.boundary_um)
                .min(1.0)
                .powf(self.params.exponent)
    }

    fn should_switch(&self, now: &SegmentFrame, next: Option<&SegmentFrame>, chi_d: f64) -> bool {
        match self.params.switching {
            SwitchRule::Progress => now.progress >= 1.0,
            SwitchRule::Distance => (1.0 - now.progress) * now.length_um <= self.params.boundary_um,
            SwitchRule::Smooth => {
                if now.progress >= 1.0 {
                    return true;
                }
                let Some(next) = next else { return false };
                let e_new = next.cross_track_um;
                let to_corner = (1.0 - now.progress) * now.length_um;
                if e_new.abs() > self.params.boundary_um || to_corner > self.params.boundary_um {
                    return false;
                }
                // Eq. 4: the current direction in the next segment's frame; eq. 5: what that
                // segment's law asks. Compare how steeply each turns towards the new line.
                let current = wrap_angle(chi_d + now.heading_rad - next.heading_rad);
                let wanted = self.approach_angle(e_new);
                let towards = -e_new.signum();
                towards * current >= towards * wanted
            }
        }
    }
}

impl Controller for LineTracker {
    fn name(&self) -> &'static str {
        "line"
    }

    fn set_goal(&mut self, goal: Goal) {
        self.goal = goal;
        self.reset();
    }

    fn goal(&self) -> &Goal {
        &self.goal
    }

    fn update(&mut self, input: &mut ControlInput) -> ControlOutput {
        let Goal::Follow { path } = &self.goal else {
            // The line tracker only follows paths.
            return ControlOutput::off();
        };
        let p = input.position_um;
        let Some(mut now) = path.frame(self.segment, p) else {
            return ControlOutput::off();
        };
        // Past the end of a segment: move on (several at once for very short segments).
        let mut switches = 0;
        loop {
            let chi_d = self.approach_angle(now.cross_track_um)
                - self.params.ki_rad_per_um_s * self.integral_um_s;
            let next = path.frame(self.segment + 1, p);
            let past_end = now.progress >= 1.0 && switches < 4;
            let early = switches == 0 && self.should_switch(&now, next.as_ref(), chi_d);
            if !(past_end || early) {
                break;
            }
            switches += 1;
            match next {
                Some(n) => {
                    self.segment += 1;
                    self.integral_um_s = 0.0;
                    now = n;
                }
                None => {
                    return ControlOutput {
                        finished: true,
                        segment: Some(self.segment),
                        cross_track_um: Some(now.cross_track_um),
                        setpoint_um: Some(now.to),
                        ..ControlOutput::off()
                    };
                }
            }
        }
        let e = now.cross_track_um;
        self.integral_um_s += e * input.dt_s;
        let chi_d = (self.approach_angle(e) - self.params.ki_rad_per_um_s * self.integral_um_s)
            .clamp(-FRAC_PI_2, FRAC_PI_2);
        let count = path.segment_count().max(1);
        ControlOutput {
            demand: Demand::Direction {
                direction: heading(now.heading_rad + chi_d),
                fraction: self.params.force_fraction,
            },
            setpoint_um: Some(now.foot()),
            segment: Some(self.segment % count),
            cross_track_um: Some(e),
            finished: false,
        }
    }

    fn reset(&mut self) {
        self.segment = 0;
        self.integral_um_s = 0.0;
    }
}
