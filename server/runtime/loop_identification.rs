//! The force-gain identification in the tick (issue 26, item 1;
//! [`crate::control::identification`]): each pair of consecutive accepted measurements of the
//! steered bead against the displacement the model predicts from the forces that acted between
//! them, and the identified gain applied where the model's force predicts motion: the
//! estimator's prediction, the allocation, the follower's reach and speed caps, and the time
//! objective.
//!
//! Like with like in time: a command acts `estimator.actuation_delay_s` after the exposure of
//! the frame it answers (the force schedule holds each force from then), the tracker measures
//! the middle of the exposure's smear, and a changed force reaches the bead through the coils'
//! L/R and the bead's velocity time constant (a first-order lag: a delay in the integral). So
//! the model's displacement between two frames is the schedule's force over the interval
//! between them shifted back by half the exposure plus that lag.

use nalgebra::Vector2;

use super::loop_core::LoopCore;
use super::telemetry::IdentificationInfo;
use crate::control::GainSample;
use crate::vision::{Detection, TrackerMode};

/// The gain's scalar must change by this much before the speed caps and the time model are
/// scaled again (relative).
const RESCALE_SPEEDS_AT: f64 = 0.01;

impl LoopCore {
    /// How far back the model's displacement between two frames looks from the later one's
    /// timestamp: half the exposure plus the input lag [s].
    fn identification_shift_s(&self) -> f64 {
        0.5 * self.config.estimator.exposure_s.max(0.0) + self.tracking.estimator.input_lag_s()
    }

    /// The oldest time the force schedule must still know at `now_s` after a frame `dt_s`
    /// long: the exposure for the estimator, and the interval to the previous frame for the
    /// identification.
    pub(super) fn forces_needed_from(&self, now_s: f64, dt_s: f64) -> f64 {
        let exposure_from = now_s - self.config.estimator.exposure_s;
        if self.tracking.gain.is_none() {
            return exposure_from;
        }
        exposure_from.min(now_s - dt_s - self.identification_shift_s())
    }

    /// A new bead or a new camera scale: the identification starts again from its prior.
    pub(super) fn reset_identification(&mut self) {
        if let Some(id) = self.tracking.gain.as_mut() {
            id.reset();
        }
        self.tracking.gain_last = None;
    }

    /// An accepted measurement `z_um` (standard error `sigma_um`) of `detection` at `now_s`,
    /// the previous frame `dt_s` before.
    pub(super) fn identify(
        &mut self,
        detection: &Detection,
        z_um: Vector2<f64>,
        sigma_um: f64,
        now_s: f64,
        dt_s: f64,
    ) {
        if self.tracking.gain.is_none() {
            return;
        }
        let shift = self.identification_shift_s();
        let drag = self.tracking.estimator.drag_n_s_per_m();
        let refined = self.config.tracker.mode == TrackerMode::Refined;
        let um_per_px = self.calibration.transform.um_per_px;
        let model_diameter_um = self.config.particle.diameter_um;
        let t = &mut self.tracking;
        let Some(id) = t.gain.as_mut() else {
            return;
        };
        if refined {
            id.diameter(2.0 * detection.radius_px * um_per_px, model_diameter_um);
        }
        if let Some((t_prev, z_prev, sigma_prev)) = t.gain_last {
            // Only consecutive frames: a lost or refused frame in between breaks the pair.
            if (now_s - dt_s - t_prev).abs() < 1e-6 {
                let predicted_um = t
                    .forces
                    .pieces(t_prev - shift, now_s - shift)
                    .iter()
                    .map(|(force_n, seconds)| force_n / drag * 1e6 * *seconds)
                    .sum::<Vector2<f64>>();
                id.update(&GainSample {
                    dt_s,
                    predicted_um,
                    measured_um: z_um - z_prev,
                    noise_var_um2: sigma_um * sigma_um + sigma_prev * sigma_prev,
                });
            }
        }
        t.gain_last = Some((now_s, z_um, sigma_um));
    }

    /// A frame without an accepted measurement: the next one starts a new pair.
    pub(super) fn identification_gap(&mut self) {
        self.tracking.gain_last = None;
    }

    /// Apply the identified gain for the coming decision (each part as configured).
    pub(super) fn apply_identification(&mut self) {
        let Some(id) = self.tracking.gain.as_ref() else {
            return;
        };
        let c = &self.config.identification;
        let matrix = id.applied_matrix();
        let scalar = id.gain();
        self.tracking
            .estimator
            .set_force_gain(c.apply_to_estimator.then_some(matrix));
        self.steering
            .set_force_gain(c.apply_to_allocation.then_some(matrix));
        if !c.apply_to_speeds {
            return;
        }
        self.steering.set_speed_scale(Some(scalar));
        let sent = self.tracking.speeds_scaled_by;
        if (scalar - sent).abs() > RESCALE_SPEEDS_AT * sent {
            self.tracking.speeds_scaled_by = scalar;
            if !self.speed_caps.is_empty() {
                self.steering
                    .set_speed_caps(self.speed_caps.iter().map(|c| c * scalar).collect());
            }
            self.refresh_time_model();
        }
    }

    /// The factor the speed caps and the time model's speeds are scaled by now (1 without
    /// identification or with `apply_to_speeds` off).
    pub(super) fn speed_scale(&self) -> f64 {
        if self.tracking.gain.is_some() && self.config.identification.apply_to_speeds {
            self.tracking.speeds_scaled_by
        } else {
            1.0
        }
    }

    /// The identification's telemetry (`None` with it off).
    pub(super) fn identification_info(&self) -> Option<IdentificationInfo> {
        let id = self.tracking.gain.as_ref()?;
        let e = id.estimate();
        let c = e.direction_correction;
        Some(IdentificationInfo {
            force_gain: e.force_gain,
            force_gain_sigma: e.force_gain_sigma,
            direction_correction: [[c[(0, 0)], c[(0, 1)]], [c[(1, 0)], c[(1, 1)]]],
            delay_s: self.config.estimator.actuation_delay_s,
            delay_source: self.timing_source,
            prior_gain: e.prior_gain,
            measured_diameter_um: id.measured_diameter_um(),
            samples: e.samples,
            excited_samples: e.excited_samples,
            applied_to_allocation: self.config.identification.apply_to_allocation,
            applied_to_estimator: self.config.identification.apply_to_estimator,
            applied_to_speeds: self.config.identification.apply_to_speeds,
            speed_scale: self.speed_scale(),
            direction_corrected: self.config.identification.direction_correction
                && id.direction_determined(),
        })
    }
}
