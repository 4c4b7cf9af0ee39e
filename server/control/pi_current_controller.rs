//! Thesis Part I II-E as it was built: a PI controller per axis on the tracker's pixel error
//! whose output is the current of the one coil on that axis's side, in the 8-bit DAC counts the
//! Arduino sent to the Elmo current sources (thesis II-F), once per 100 ms frame.
//!
//! Per axis k, with e_k the setpoint minus the position in pixels:
//!
//!   u_k = Kp e_k + Ki sum_{frames} e_k,   counts_k = clamp(round(u_k), -full_scale, full_scale),
//!
//! and the coil on the side u_k points to (+x for u_x > 0, -x for u_x < 0; the same for y)
//! gets |counts_k| / full_scale of `full_scale_a`; the other coil of the pair is off. The force
//! goes with the current squared (PHYSICS.md: F = I^T Q I), so the loop gain falls to zero at
//! the target: the thesis's slow final approach and its integral-driven overshoot (its Fig. 9).
//! The integral is the sum of the errors of every frame (not an integral over seconds), as the
//! thesis's "Ki" reads in a loop that runs once per frame, and it has no anti-windup.
//!
//! The thesis states neither unit. This reading is the one under which its own gains reproduce
//! its Table I on the twin (see the report's notes); its old reading as a velocity gain
//! ([`super::PiController`], `reproduce`'s `thesis_pi`) is kept as an ablation.

use nalgebra::Vector2;
use serde::{Deserialize, Serialize};

use super::controller::{ControlInput, ControlOutput, Controller, Demand, Goal};

/// Gains and settings of the current-output PI.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PiCurrentParams {
    /// Proportional gain [DAC counts per pixel]. Default 13 (thesis Fig. 9).
    pub kp_counts_per_px: f64,
    /// Integral gain [DAC counts per pixel and frame]: the sum of each frame's error. Default
    /// 0.5 (thesis Fig. 9).
    pub ki_counts_per_px: f64,
    /// Pixel size the error is measured in [um/px]. Default 2.34 (the thesis's camera).
    pub um_per_px: f64,
    /// The DAC's full scale [counts]. Default 255 (8 bits).
    pub full_scale_counts: f64,
    /// Current at full scale [A]; at most `coils.max_current_a`. Default 0.8.
    pub full_scale_a: f64,
    /// Distance at which the next waypoint is given [um]. Default 23.4 (thesis: 10 px).
    pub switch_radius_um: f64,
    /// Hold the integral term within full scale (it cannot command more than the DAC gives).
    /// Default true.
    pub clamp_integral: bool,
}

impl Default for PiCurrentParams {
    fn default() -> Self {
        PiCurrentParams {
            kp_counts_per_px: 13.0,
            ki_counts_per_px: 0.5,
            um_per_px: 2.34,
            full_scale_counts: 255.0,
            full_scale_a: 0.8,
            switch_radius_um: 23.4,
            clamp_integral: true,
        }
    }
}

impl PiCurrentParams {
    /// Every setting within its range in [`super::gain_spec::PI_CURRENT`].
    pub fn validate(&self) -> Result<(), super::controller::ParamError> {
        super::gain_spec::check_all(super::gain_spec::PI_CURRENT, self)
    }
}

#[derive(Clone, Debug, Default)]
pub struct PiCurrentController {
    pub params: PiCurrentParams,
    goal: Goal,
    waypoint: usize,
    /// Sum of each frame's error per axis [px].
    error_sum_px: Vector2<f64>,
}

impl PiCurrentController {
    pub fn new(params: PiCurrentParams) -> Self {
        PiCurrentController {
            params,
            ..Default::default()
        }
    }

    /// The DAC counts per axis for an error and an error sum [px]: whole counts (the DAC
    /// takes integers), within full scale.
    pub fn counts(&self, error_px: Vector2<f64>, sum_px: Vector2<f64>) -> Vector2<f64> {
        let p = &self.params;
        let u = error_px * p.kp_counts_per_px + sum_px * p.ki_counts_per_px;
        u.map(|c| c.round().clamp(-p.full_scale_counts, p.full_scale_counts))
    }

    /// The four coil currents [+x, -x, +y, -y] for `counts` per axis [A].
    pub fn currents_a(&self, counts: Vector2<f64>) -> [f64; 4] {
        let per_count = self.params.full_scale_a / self.params.full_scale_counts;
        let mut out = [0.0; 4];
        for (axis, plus, minus) in [(0, 0, 1), (1, 2, 3)] {
            let c = counts[axis];
            if c > 0.0 {
                out[plus] = c * per_count;
            } else if c < 0.0 {
                out[minus] = -c * per_count;
            }
        }
        out
    }
}

impl Controller for PiCurrentController {
    fn name(&self) -> &'static str {
        "pi_current"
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
        let error_px = (setpoint - p) / self.params.um_per_px;
        self.error_sum_px += error_px;
        let ki = self.params.ki_counts_per_px;
        if self.params.clamp_integral && ki > 0.0 {
            let most = self.params.full_scale_counts / ki;
            self.error_sum_px = self.error_sum_px.map(|x| x.clamp(-most, most));
        }
        let counts = self.counts(error_px, self.error_sum_px);
        ControlOutput {
            demand: Demand::Currents {
                currents_a: self.currents_a(counts),
            },
            setpoint_um: Some(setpoint),
            segment: matches!(self.goal, Goal::Follow { .. }).then_some(self.waypoint),
            cross_track_um: None,
            finished,
        }
    }

    fn reset(&mut self) {
        self.waypoint = 0;
        self.error_sum_px = Vector2::zeros();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_coil_per_axis_at_the_counts_the_gains_give() {
        let c = PiCurrentController::new(PiCurrentParams::default());
        // 10 px right and 2 px down, no sum: 130 counts on +x, 26 on -y; whole counts only.
        let counts = c.counts(Vector2::new(10.0, -2.0), Vector2::zeros());
        assert_eq!(counts, Vector2::new(130.0, -26.0));
        assert_eq!(
            c.counts(Vector2::new(0.03, -0.05), Vector2::zeros()),
            Vector2::new(0.0, -1.0)
        );
        let i = c.currents_a(counts);
        assert!((i[0] - 130.0 / 255.0 * 0.8).abs() < 1e-15 && i[1] == 0.0);
        assert!(i[2] == 0.0 && (i[3] - 26.0 / 255.0 * 0.8).abs() < 1e-15);
        // Full scale at most: 0.8 A.
        let big = c.counts(Vector2::new(-400.0, 0.0), Vector2::new(-1e4, 0.0));
        assert_eq!(big.x, -255.0);
        assert_eq!(c.currents_a(big)[1], 0.8);
    }

    #[test]
    fn the_integral_term_is_held_within_full_scale() {
        use crate::control::controller::{ControlInput, ForceReach};
        struct NoReach;
        impl ForceReach for NoReach {
            fn max_speed_um_s(&mut self, _: Vector2<f64>) -> f64 {
                0.0
            }
        }
        let mut c = PiCurrentController::new(PiCurrentParams::default());
        c.set_goal(Goal::Hold {
            target_um: Vector2::new(1000.0, 0.0),
        });
        let step = |c: &mut PiCurrentController, x: f64| {
            let mut reach = NoReach;
            let mut input = ControlInput {
                time_s: 0.0,
                dt_s: 0.1,
                position_um: Vector2::new(x, 0.0),
                velocity_um_s: Vector2::zeros(),
                drift_um_s: Vector2::zeros(),
                reach: &mut reach,
            };
            match c.update(&mut input).demand {
                Demand::Currents { currents_a } => currents_a,
                other => panic!("{other:?}"),
            }
        };
        // A hundred frames 400 px short: the sum would reach 40000 px; held at 255 / 0.5.
        for _ in 0..100 {
            step(&mut c, 64.0);
        }
        assert_eq!(c.error_sum_px.x, 510.0);
        // Past the target the term unwinds from full scale at once, not from 40000 px.
        let i = step(&mut c, 1000.0 + 2.34 * 20.0);
        // 13 (-20) + 0.5 (510 - 20) = -15 counts: the -x coil.
        assert!((i[1] - 15.0 / 255.0 * 0.8).abs() < 1e-12, "{i:?}");
        assert_eq!(i[0], 0.0);
    }
}
