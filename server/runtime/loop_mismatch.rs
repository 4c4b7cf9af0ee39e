//! The model-mismatch monitor in the tick (issue 26, item 4;
//! [`crate::vision::innovation_monitor`]) and what is calibrated and what is not.
//!
//! Every measurement the estimator sees feeds the NIS consistency test: an accepted one its
//! normalised innovation squared, a refused one (and the restart after three refusals) the
//! outlier gate's square; a new start of the filter (a new bead, a new camera scale) starts
//! the window again.
//! When the verdict changes the loop sends `model_mismatch` (or `model_matched`) as an event;
//! the telemetry carries it each tick (`model_mismatch`, `innovations`), with what is still
//! nominal (`calibration_status`) so neither the page nor a recorded run can pass a figure
//! off as calibrated.

use super::loop_core::LoopCore;
use super::telemetry::{CalibrationStatus, Event, InnovationsInfo};
use crate::physics::FieldModelKind;
use crate::vision::kalman_estimator::{EstimatorError, Innovation};
use crate::vision::marker_calibration::TransformSource;
use crate::vision::Verdict;

impl LoopCore {
    /// What the estimator made of this frame's measurement at `now_s`.
    pub(super) fn watch_innovation(
        &mut self,
        result: &Result<Innovation, EstimatorError>,
        now_s: f64,
    ) {
        let Some(monitor) = self.tracking.monitor.as_mut() else {
            return;
        };
        let gate = self.config.estimator.outlier_gate_sigma;
        let verdict = match result {
            // Refused three times in a row and restarted at the measurement: the strongest
            // evidence the model is off, not a new start.
            Ok(i) if i.restarted && i.distance_sigma > gate => monitor.observe(now_s, gate * gate),
            // A new start (a new bead, a new camera scale, the first frame).
            Ok(i) if i.restarted => {
                monitor.restart();
                Verdict::Same
            }
            Ok(i) => monitor.observe(now_s, i.distance_sigma * i.distance_sigma),
            Err(EstimatorError::Outlier { gate_sigma, .. }) => {
                monitor.observe(now_s, gate_sigma * gate_sigma)
            }
            Err(_) => Verdict::Same,
        };
        match verdict {
            Verdict::Same => {}
            Verdict::Mismatch { mean_nis, band } => self.events.push(Event::ModelMismatch {
                time_s: now_s,
                mean_nis,
                band,
            }),
            Verdict::Matched => self.events.push(Event::ModelMatched { time_s: now_s }),
        }
    }

    /// The telemetry's `model_mismatch`.
    pub(super) fn model_mismatch(&self) -> bool {
        self.tracking.monitor.as_ref().is_some_and(|m| m.mismatch())
    }

    /// The telemetry's `innovations` (`None` with `identification.mismatch_monitor` off).
    pub(super) fn innovations_info(&self) -> Option<InnovationsInfo> {
        let monitor = self.tracking.monitor.as_ref()?;
        let state = monitor.state();
        Some(InnovationsInfo {
            mean_nis: state.map(|s| s.mean_nis),
            band: state.map(|s| s.band),
            samples: state.map_or(0, |s| s.samples),
            window_s: self.config.identification.mismatch_window_s,
            verdict: state.map(|s| s.verdict),
            outside_s: state
                .and_then(|s| s.outside_since_s)
                .map(|t| (self.timer.time_s - t).max(0.0)),
            model_mismatch: monitor.mismatch(),
        })
    }

    /// What is calibrated and what is still the nominal guess.
    pub(super) fn calibration_status(&self) -> CalibrationStatus {
        let camera = match self.calibration.source {
            TransformSource::Calibrated(_) => "calibrated",
            TransformSource::Nominal => "nominal",
        };
        // The delay and exposure are whatever `[estimator]` says until they are identified.
        let timing = self.timing_source;
        let field = match self.config.field.model {
            FieldModelKind::Poly55 => "fitted",
            FieldModelKind::Solenoid => "nominal",
        };
        let mut uncalibrated = Vec::new();
        if camera == "nominal" {
            uncalibrated.push("camera");
        }
        if timing == "configured" {
            uncalibrated.push("timing");
        }
        if field == "nominal" {
            uncalibrated.push("field");
        }
        CalibrationStatus {
            camera,
            timing,
            field,
            uncalibrated,
        }
    }
}
