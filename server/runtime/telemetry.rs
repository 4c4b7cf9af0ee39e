//! What the loop publishes: the latest state every tick (a `watch`), and events (a
//! `broadcast`). All positions carry their frame and unit in their names.

use serde::Serialize;

use super::safety::Fault;
use crate::config::ControlConfig;
use crate::control::Demand;
use crate::control::Mode;
use crate::geometry::PixelTransform;
use crate::rig::sim::BeadTruth;
use crate::vision::MarkerCalibration;

/// Revisions per resource: a client refetches only what changed.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, utoipa::ToSchema)]
pub struct Revisions {
    pub target: u64,
    pub waypoints: u64,
    pub obstacles: u64,
    pub controller: u64,
    pub mode: u64,
    pub calibration: u64,
    pub particles: u64,
}

/// A resource with a revision (the keys of [`Revisions`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, utoipa::ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum Resource {
    Target,
    Waypoints,
    Obstacles,
    Controller,
    Mode,
    Calibration,
    Particles,
}

impl Revisions {
    /// The revision of `resource` now.
    pub fn of(mut self, resource: Resource) -> u64 {
        *self.slot(resource)
    }

    fn slot(&mut self, resource: Resource) -> &mut u64 {
        match resource {
            Resource::Target => &mut self.target,
            Resource::Waypoints => &mut self.waypoints,
            Resource::Obstacles => &mut self.obstacles,
            Resource::Controller => &mut self.controller,
            Resource::Mode => &mut self.mode,
            Resource::Calibration => &mut self.calibration,
            Resource::Particles => &mut self.particles,
        }
    }

    /// Count a change of `resource`; its new revision.
    pub fn bump(&mut self, resource: Resource) -> u64 {
        let r = self.slot(resource);
        *r += 1;
        *r
    }
}

#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, utoipa::ToSchema)]
pub struct FrameInfo {
    pub seq: u64,
    /// Exposure time on the rig's clock (simulated time on the twin) [s].
    pub timestamp_s: f64,
    /// Wall-clock time the frame reached the loop, Unix epoch [ms]: end-to-end latency is the
    /// display time minus this.
    pub captured_unix_ms: f64,
    pub width: u32,
    pub height: u32,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, utoipa::ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum TrackState {
    /// Not started: no bead selected yet.
    Searching,
    Tracking,
    Lost,
    /// The marker plate is under the microscope.
    Calibrating,
}

#[derive(Clone, Debug, PartialEq, Serialize, utoipa::ToSchema)]
pub struct TrackingInfo {
    pub state: TrackState,
    /// Last detection [px].
    pub x_px: Option<f64>,
    pub y_px: Option<f64>,
    pub radius_px: Option<f64>,
    pub err_px: Option<f64>,
    /// How long the bead has been lost [s].
    pub lost_for_s: f64,
    /// Why it is lost.
    pub message: Option<String>,
}

#[derive(Clone, Copy, Debug, PartialEq, Serialize, utoipa::ToSchema)]
pub struct EstimateInfo {
    pub x_um: f64,
    pub y_um: f64,
    pub vx_um_s: f64,
    pub vy_um_s: f64,
    /// Standard deviation of the position [um] (largest axis).
    pub sigma_um: f64,
    /// Water drift the estimator infers [um/s].
    pub drift_x_um_s: f64,
    pub drift_y_um_s: f64,
}

#[derive(Clone, Copy, Debug, PartialEq, Serialize, utoipa::ToSchema)]
pub struct ParticleInfo {
    pub id: u32,
    pub x_px: f64,
    pub y_px: f64,
    pub radius_px: f64,
    /// In the rig frame through the calibration [um].
    pub x_um: f64,
    pub y_um: f64,
    /// The steered bead.
    pub steered: bool,
}

#[derive(Clone, Copy, Debug, PartialEq, Serialize, utoipa::ToSchema)]
pub struct ObstacleInfo {
    /// Centre now [um].
    pub x_um: f64,
    pub y_um: f64,
    pub radius_um: f64,
    pub boundary_um: f64,
    pub moving: bool,
    /// Centre at t = 0 and the motion, as given: what `move_obstacle` takes back, so a client
    /// can move or resize a moving obstacle without stopping it [um].
    pub base_x_um: f64,
    pub base_y_um: f64,
    pub motion: crate::planning::ObstacleMotion,
}

#[derive(Clone, Debug, PartialEq, Serialize, utoipa::ToSchema)]
pub struct PlannerInfo {
    pub status: crate::planning::StepStatus,
    pub sub_target_um: Option<[f64; 2]>,
    pub local_minimum: bool,
    pub stuck: bool,
    pub escaping: bool,
    pub replanned: bool,
}

/// Milliseconds per stage of the last tick, and the loop's period statistics.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, utoipa::ToSchema)]
pub struct Timing {
    /// Waiting for and receiving the frame.
    pub capture_ms: f64,
    pub track_ms: f64,
    /// Full-frame detection of every bead.
    pub detect_ms: f64,
    pub control_ms: f64,
    pub allocate_ms: f64,
    pub apply_ms: f64,
    /// Everything after the frame arrived.
    pub processing_ms: f64,
    /// Nominal loop period [ms].
    pub nominal_period_ms: f64,
    /// Time between the last two frames [ms].
    pub period_ms: f64,
    /// Median and 99th percentile of the period over the last ticks [ms].
    pub period_p50_ms: f64,
    pub period_p99_ms: f64,
    /// 99th percentile of |period - nominal| [ms].
    pub jitter_p99_ms: f64,
    /// Ticks per second over the last ticks.
    pub fps: f64,
}

#[derive(Clone, Debug, PartialEq, Serialize, utoipa::ToSchema)]
pub struct CalibrationInfo {
    /// The transform in use.
    pub transform: PixelTransform,
    /// `calibrated` (from the file) or `nominal`.
    pub source: &'static str,
    /// The marker-plate view is up.
    pub active: bool,
    /// A result waiting to be accepted.
    pub pending: Option<MarkerCalibration>,
}

/// Mode jog's bounds and the demand in force (`runtime::loop_jog`).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, utoipa::ToSchema)]
pub struct JogInfo {
    /// The fastest jog demand accepted (`loop.jog_max_speed_um_s`) [um/s].
    pub max_speed_um_s: f64,
    /// How long a demand holds unless sent again (`loop.jog_timeout_s`) [s].
    pub timeout_s: f64,
    /// The velocity demanded through the water now, zero once it expired [um/s]; null outside
    /// mode jog and before the first demand.
    pub velocity_um_s: Option<[f64; 2]>,
    /// Until the demand expires [s]; null when there is none or it is zero.
    pub expires_in_s: Option<f64>,
}

/// The online force-gain identification of the steered bead (issue 26,
/// [`crate::control::identification`]); the telemetry's `identification`, null with
/// `identification.enabled` off.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, utoipa::ToSchema)]
pub struct IdentificationInfo {
    /// The bead's speed over the model's for the same force (scalar least squares).
    pub force_gain: f64,
    /// Its standard deviation.
    pub force_gain_sigma: f64,
    /// The identified 2x2 gain divided by `force_gain`, rows: identity when the model's error
    /// is a pure scale.
    pub direction_correction: [[f64; 2]; 2],
    /// The exposure-to-actuation delay the loop compares with [s].
    pub delay_s: f64,
    /// Where `delay_s` comes from: `configured` (`estimator.actuation_delay_s`) or `identified`
    /// (a timing identification, this session's or the saved one loaded at start).
    pub delay_source: &'static str,
    /// The gain it started from: (measured diameter / model diameter)^2, or 1.
    pub prior_gain: f64,
    /// The steered bead's mean measured diameter (refined tracker) [um].
    pub measured_diameter_um: Option<f64>,
    /// Frame pairs seen, and those with enough motion to move the gain.
    pub samples: u64,
    pub excited_samples: u64,
    /// Where the gain is applied (`[identification]`).
    pub applied_to_allocation: bool,
    pub applied_to_estimator: bool,
    pub applied_to_speeds: bool,
    /// The factor the follower's speed caps and the time model's speeds are scaled by now (the
    /// gain's scalar when it last moved by 1 %; 1 with `apply_to_speeds` off).
    pub speed_scale: f64,
    /// The allocation goes through the 2x2 now (else the scalar): it is on and determined.
    pub direction_corrected: bool,
}

/// The model-mismatch monitor (issue 26, item 4; [`crate::vision::innovation_monitor`]): the
/// state estimator's normalised innovations squared (NIS) against their chi-square band; the
/// telemetry's `innovations`, null with `identification.mismatch_monitor` off.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, utoipa::ToSchema)]
pub struct InnovationsInfo {
    /// Mean NIS over the window: 2 when the estimator's model describes the bead; null until
    /// the window holds enough frames.
    pub mean_nis: Option<f64>,
    /// The band the mean stays in with a right model, [low, high].
    pub band: Option<[f64; 2]>,
    /// Frames in the window.
    pub samples: usize,
    /// The window (`identification.mismatch_window_s`) [s].
    pub window_s: f64,
    /// Where the mean is now: `consistent` (in the band), `optimistic` (above it: the bead does
    /// worse than the model allows; held for `identification.mismatch_hold_s` it is
    /// `model_mismatch`) or `pessimistic` (below it: the estimate is better than it claims);
    /// null until judged.
    pub verdict: Option<&'static str>,
    /// How long the mean has been above the band [s]; null while not.
    pub outside_s: Option<f64>,
    /// The verdict, as the telemetry's `model_mismatch`.
    pub model_mismatch: bool,
}

/// What is calibrated and what is still the nominal guess: a figure measured with an
/// uncalibrated camera is in nominal micrometres.
#[derive(Clone, Debug, PartialEq, Serialize, utoipa::ToSchema)]
pub struct CalibrationStatus {
    /// The pixel-to-rig transform: `calibrated` (marker plate) or `nominal`.
    pub camera: &'static str,
    /// The actuation delay and exposure: `configured` (`[estimator]`) or `identified`.
    pub timing: &'static str,
    /// The field model: `fitted` (a Poly55 fit of measured samples) or `nominal` (the solenoid
    /// model of the coils' drawings).
    pub field: &'static str,
    /// Those of `camera`, `timing`, `field` that are not calibrated.
    pub uncalibrated: Vec<&'static str>,
}

/// A timing identification (issue 26, item 2; [`crate::control::timing_identification`]).
#[derive(Clone, Debug, Default, PartialEq, Serialize, utoipa::ToSchema)]
pub struct TimingIdentificationInfo {
    /// `running`, `done` or `failed`.
    pub state: &'static str,
    /// Share of the excitation commanded (0..1).
    pub progress: f64,
    /// The exposure-to-actuation delay found, and its 95 % interval [s].
    pub delay_s: Option<f64>,
    pub delay_interval_s: Option<[f64; 2]>,
    /// The exposure: identified, or the configured one (see `exposure_refused`) [s].
    pub exposure_s: Option<f64>,
    pub exposure_interval_s: Option<[f64; 2]>,
    /// Why the exposure was not identified (the response cannot tell it from a delay).
    pub exposure_refused: Option<String>,
    /// The bead's speed over the model's in the fit.
    pub gain: Option<f64>,
    /// RMS position residual with the timing found, and with the timing it was told [um].
    pub rms_residual_um: Option<f64>,
    pub rms_residual_told_um: Option<f64>,
    /// Frames fitted, and those left out as outliers.
    pub frames: usize,
    pub left_out: usize,
    /// Why it failed.
    pub message: Option<String>,
}

/// The whole state after one tick.
#[derive(Clone, Debug, PartialEq, Serialize, utoipa::ToSchema)]
pub struct Telemetry {
    /// Ticks since start.
    pub tick: u64,
    /// Loop time (the frame's timestamp) [s].
    pub time_s: f64,
    /// On the digital twin.
    pub simulated: bool,
    pub frame: FrameInfo,
    pub mode: Mode,
    pub faults: Vec<Fault>,
    pub tracking: TrackingInfo,
    pub estimate: Option<EstimateInfo>,
    pub particles: Vec<ParticleInfo>,
    pub target_um: Option<[f64; 2]>,
    pub waypoints_um: Vec<[f64; 2]>,
    pub waypoints_closed: bool,
    /// The sub-targets the combined planner follows, or the last A* plan [um].
    pub planned_path_um: Vec<[f64; 2]>,
    pub segment: Option<usize>,
    /// The controller says its goal is reached (an open path ended, or the target held).
    pub finished: bool,
    pub cross_track_um: Option<f64>,
    /// The speed schedule's cruise cap on the present segment, while following a path with
    /// the force-authority map ready (`loop.speed_schedule`) [um/s].
    pub speed_cap_um_s: Option<f64>,
    /// Mode jog: its bounds, and the demand in force.
    pub jog: JogInfo,
    pub setpoint_um: Option<[f64; 2]>,
    pub obstacles: Vec<ObstacleInfo>,
    pub planner: Option<PlannerInfo>,
    pub demand: Demand,
    /// Applied currents [A], +x, -x, +y, -y.
    pub currents_a: [f64; 4],
    pub max_current_a: f64,
    pub force_request_n: [f64; 2],
    pub force_n: [f64; 2],
    pub saturated: bool,
    pub control: ControlConfig,
    /// The force-gain identification; null when it is off.
    pub identification: Option<IdentificationInfo>,
    /// The state estimator's model no longer describes the bead (the innovations have been
    /// above their chi-square band for `identification.mismatch_hold_s`): identify again.
    pub model_mismatch: bool,
    pub innovations: Option<InnovationsInfo>,
    pub calibration_status: CalibrationStatus,
    /// The timing identification (`POST /identify {"what": "timing"}`): running, or the last
    /// one's result; null before the first.
    pub timing_identification: Option<TimingIdentificationInfo>,
    pub timing: Timing,
    pub revisions: Revisions,
    pub calibration: CalibrationInfo,
    /// The twin's ground truth (simulated); absent on a real rig.
    pub truth: Option<Vec<BeadTruth>>,
}

/// Something that happened, for every client.
#[derive(Clone, Debug, PartialEq, Serialize, utoipa::ToSchema)]
#[serde(tag = "event", rename_all = "snake_case")]
pub enum Event {
    Fault {
        fault: Fault,
    },
    FaultsCleared {
        time_s: f64,
    },
    ModeChanged {
        from: Mode,
        to: Mode,
        time_s: f64,
    },
    TrackLost {
        time_s: f64,
        message: String,
    },
    TrackRecovered {
        time_s: f64,
    },
    /// The control loop thread crashed (a panic): the safety gate zeroed the coils
    /// (`coils_zero`: the driver confirmed) and the server stops.
    LoopCrashed {
        message: String,
        coils_zero: bool,
    },
    /// A resource changed: refetch it.
    Changed {
        resource: Resource,
        revision: u64,
    },
    /// The bead came within `recording.arrive_um` of the target while driving to it.
    Arrived {
        time_s: f64,
        target_um: [f64; 2],
        distance_um: f64,
    },
    /// Following an open path, the controller reached its end.
    PathDone {
        time_s: f64,
    },
    /// The estimator's innovations left their chi-square band for the hold time: the model
    /// (force gain, delay, drift) no longer describes the bead.
    ModelMismatch {
        time_s: f64,
        mean_nis: f64,
        band: [f64; 2],
    },
    /// The innovations have been back in their band for the hold time.
    ModelMatched {
        time_s: f64,
    },
    /// A timing identification found the delay (and the exposure, when the response tells it)
    /// and the loop uses them now.
    TimingIdentified {
        time_s: f64,
        delay_s: f64,
        /// Its 95 % interval [s].
        delay_interval_s: [f64; 2],
        /// The exposure the loop uses now: identified, or as configured [s].
        exposure_s: f64,
        exposure_identified: bool,
        rms_residual_um: f64,
    },
    /// A timing identification ended without a result (the bead lost, a fault, a response
    /// that does not determine the delay).
    TimingFailed {
        time_s: f64,
        message: String,
    },
    /// A recorded run started.
    RunStarted {
        run_id: i64,
        name: String,
    },
    /// A recorded run stopped: `reason` is `requested`, `disk_limit`, `total_disk_limit`,
    /// `write_error: ...` or `shutdown`.
    RunStopped {
        run_id: i64,
        status: String,
        reason: String,
    },
}
