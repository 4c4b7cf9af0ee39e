//! The loop's state, grouped by what it is about: tracking, the operator's scene, the
//! calibration, the tick timer and the last steering step.

use std::sync::Arc;

use nalgebra::Vector2;

use super::telemetry::{ParticleInfo, Timing};
use super::timing::{PeriodStats, TickClock};
use crate::control::{Allocation, ControlOutput, Path};
use crate::frame::Frame;
use crate::geometry::PixelTransform;
use crate::planning::{Obstacle, PlanStep};
use crate::vision::marker_calibration::TransformSource;
use crate::vision::{
    Detection, ForceSchedule, KalmanEstimator, MarkerCalibration, MultiTracker, Tracker,
};

/// The tracker, the estimator and what they last saw.
pub(crate) struct TrackingState {
    pub(crate) tracker: Tracker,
    pub(crate) multi: MultiTracker,
    pub(crate) estimator: KalmanEstimator,
    pub(crate) last_frame: Option<Arc<Frame>>,
    pub(crate) last_detection: Option<Detection>,
    pub(crate) lost_since_s: Option<f64>,
    pub(crate) lost_message: Option<String>,
    pub(crate) particles: Vec<ParticleInfo>,
    /// The forces commanded and when each acts on the bead, `estimator.actuation_delay_s`
    /// after the frame it answers (zero from when the coils are zeroed).
    pub(crate) forces: ForceSchedule,
    /// The force-gain identification (issue 26); `None` with `identification.enabled` off.
    pub(crate) gain: Option<crate::control::ForceGainIdentifier>,
    /// The last accepted measurement it saw: (timestamp [s], position [um], sigma [um]).
    pub(crate) gain_last: Option<(f64, Vector2<f64>, f64)>,
    /// The gain's scalar the speed caps and the time model were last scaled by.
    pub(crate) speeds_scaled_by: f64,
    /// This frame's tracker position (timestamp [s], position [um]) whether or not the
    /// estimator accepted it; `None` when the tracker found nothing (the timing
    /// identification fits the raw response).
    pub(crate) measured: Option<(f64, Vector2<f64>)>,
    /// The model-mismatch monitor; `None` with `identification.mismatch_monitor` off.
    pub(crate) monitor: Option<crate::vision::InnovationMonitor>,
}

/// What the operator set up: the goals and the obstacles.
#[derive(Default)]
pub(crate) struct SceneState {
    pub(crate) target_um: Option<Vector2<f64>>,
    pub(crate) waypoints: Path,
    pub(crate) obstacles: Vec<Obstacle>,
    /// The combined planner's sub-targets, or the last A* plan [um].
    pub(crate) planned_path_um: Vec<Vector2<f64>>,
}

/// The pixel-to-rig transform and the marker-plate calibration in progress.
pub(crate) struct CalibrationState {
    pub(crate) transform: PixelTransform,
    pub(crate) source: TransformSource,
    /// The marker plate is under the microscope.
    pub(crate) active: bool,
    pub(crate) pending: Option<MarkerCalibration>,
}

/// Tick count, loop time and the stage timings of the last tick.
pub(crate) struct TickTimer {
    pub(crate) tick: u64,
    /// The last frame's timestamp [s].
    pub(crate) time_s: f64,
    pub(crate) captured_unix_ms: f64,
    pub(crate) last_arrival_s: Option<f64>,
    pub(crate) period_stats: PeriodStats,
    pub(crate) timing: Timing,
}

/// The last steering step's results, for telemetry.
pub(crate) struct SteeringState {
    pub(crate) output: ControlOutput,
    pub(crate) allocation: Allocation,
    pub(crate) plan_step: Option<PlanStep>,
}

/// Stage laps on the tick clock [ms].
pub(crate) struct Lap<'a> {
    clock: &'a dyn TickClock,
    at_s: f64,
}

impl<'a> Lap<'a> {
    pub(crate) fn new(clock: &'a dyn TickClock) -> Self {
        Lap {
            clock,
            at_s: clock.monotonic_s(),
        }
    }

    /// Milliseconds since the last lap.
    pub(crate) fn next(&mut self) -> f64 {
        let now = self.clock.monotonic_s();
        let ms = (now - self.at_s) * 1e3;
        self.at_s = now;
        ms
    }
}
