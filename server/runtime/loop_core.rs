//! The control loop's state and one tick of it, single-threaded: the loop shell
//! ([`super::control_loop`]) and the experiment suite both drive a [`LoopCore`].
//!
//! One tick: frame -> tracker -> estimator -> [`Steering::step`] (controller or planner, then
//! allocation) -> limits -> coils. The tick is a function of the frame, the state and the commands
//! applied before it, with hardware I/O at its two ends: it reads no clock and never sleeps. The
//! stage timings it reports come from the [`TickClock`] its caller passes in (the wall clock in
//! the shell, none in the suite), and only ever go to telemetry, so a run is the same bit for bit
//! however fast the machine is. Faults latch and zero the coils; a lost bead zeroes them at once
//! and latches a fault when it stays lost while driving.
//!
//! Its state, grouped, is in [`super::loop_state`]; tracking in [`super::loop_tracking`];
//! commands in [`super::loop_commands`] (calibration in [`super::loop_calibration`], planning
//! on demand in [`super::loop_planning`]); the telemetry projection in
//! [`super::loop_telemetry`].

use std::sync::Arc;

use nalgebra::Vector2;

use super::loop_state::{
    CalibrationState, Lap, SceneState, SteeringState, TickTimer, TrackingState,
};
use super::safety::{Fault, FaultKind, LimitedCoils};
use super::safety_gate::SafetyGate;
use super::telemetry::{Event, Resource, Revisions, Timing};
use super::timing::{NoTickClock, PeriodStats, TickClock};
use crate::config::Config;
use crate::control::{
    Allocation, BeadState, ControlOutput, Decision, Mode, Steering, SteeringInput,
};
use crate::frame::Frame;
use crate::geometry::PixelTransform;
use crate::physics::{Currents, FieldModelError};
use crate::planning::{CombinedPlanner, GridBounds, PathPlanner, PlanError};
use crate::rig::{Camera, CoilDriver, RigError, TwinExtras};
use crate::vision::marker_calibration::{self, TransformSource};
use crate::vision::{ForceSchedule, KalmanEstimator, MultiTracker, StateEstimate, Tracker};

pub use crate::rig::Rig;

#[derive(Debug, thiserror::Error)]
pub enum LoopError {
    #[error(transparent)]
    Field(#[from] FieldModelError),
    #[error("planning: {0}")]
    Planning(#[from] PlanError),
    #[error("calibration: {0}")]
    Calibration(#[from] marker_calibration::CalibrationError),
    #[error(transparent)]
    Timing(#[from] crate::config::timing_file::TimingFileError),
    /// A thread of the loop could not be started.
    #[error("could not start {0}")]
    Thread(String),
}

/// What one tick produced.
pub struct TickOutcome {
    pub telemetry: super::Telemetry,
    /// The frame, to stream (absent when the camera failed).
    pub frame: Option<Arc<Frame>>,
    pub events: Vec<Event>,
    /// When the frame arrived, on the tick clock [s] (the shell measures processing from it).
    pub arrived_s: f64,
}

pub struct LoopCore {
    pub(super) config: Config,
    pub(super) camera: Box<dyn Camera>,
    pub(super) coils: LimitedCoils,
    /// The gate in front of the coil driver, shared with the API (its e-stop trips it).
    pub(super) gate: SafetyGate,
    pub(super) sim: Option<Box<dyn TwinExtras>>,
    pub(super) steering: Steering,
    /// Plans on demand (`POST plan`, the cost map); the combined planner has its own.
    pub(super) path_planner: PathPlanner,
    pub(super) mode: Mode,
    pub(super) tracking: TrackingState,
    pub(super) scene: SceneState,
    pub(super) calibration: CalibrationState,
    pub(super) timer: TickTimer,
    pub(super) last: SteeringState,
    pub(super) faults: Vec<Fault>,
    pub(super) revisions: Revisions,
    pub(super) events: Vec<Event>,
    /// The force-authority map, once computed (`loop.speed_schedule`).
    pub(super) speed_map: Option<std::sync::Arc<crate::authority::AuthorityMap>>,
    /// The follower's cruise cap per segment of the waypoint path now followed [um/s].
    pub(super) speed_caps: Vec<f64>,
    /// A timing identification under way, and the last one's result (`loop_timing`).
    pub(super) timing_run: Option<super::loop_timing::TimingRun>,
    pub(super) timing_outcome: Option<super::loop_timing::TimingOutcome>,
    /// Where the delay and exposure come from: `configured` or `identified`.
    pub(super) timing_source: &'static str,
}

pub(super) fn pair(v: Vector2<f64>) -> [f64; 2] {
    [v.x, v.y]
}

/// The planning grid over what the camera sees through `transform`.
pub(super) fn camera_bounds(config: &Config, transform: &PixelTransform) -> GridBounds {
    let (lo, hi) = transform.field_of_view_um(config.camera.width_px, config.camera.height_px);
    GridBounds {
        x_min_um: lo.x,
        y_min_um: lo.y,
        x_max_um: hi.x,
        y_max_um: hi.y,
    }
}

impl LoopCore {
    /// The loop over `rig` with the nominal pixel-to-rig transform (centred, nominal scale).
    pub fn new(config: Config, rig: Rig) -> Result<LoopCore, LoopError> {
        let c = &config.camera;
        let transform = PixelTransform::centred(c.width_px, c.height_px, c.nominal_um_per_px);
        Self::with_transform(config, rig, transform, TransformSource::Nominal)
    }

    /// The loop over `rig` with the camera's pixel-to-rig `transform` (from the calibration
    /// file or nominal: reading the file is the caller's I/O).
    pub fn with_transform(
        config: Config,
        rig: Rig,
        transform: PixelTransform,
        source: TransformSource,
    ) -> Result<LoopCore, LoopError> {
        let model = crate::config::force_model(&config)?;
        let bounds = camera_bounds(&config, &transform);
        let nominal_period_s = 1.0 / config.control_loop.rate_hz;
        let mut steering = Steering::new(
            model,
            config.coils.max_current_a,
            config.control.build_controller(),
            config.control.allocator.build(),
            CombinedPlanner::new(&config.planning, &config.rig, bounds)?,
        );
        // The rate schedule's delay (issue 26, item 5): the configured one, until a timing
        // identification sets the one it found (`LoopCore::apply_timing`).
        steering.set_actuation_delay(Some(config.estimator.actuation_delay_s));
        let gate = SafetyGate::new(rig.coils);
        Ok(LoopCore {
            camera: rig.camera,
            coils: LimitedCoils::new(Box::new(gate.coils()), config.coils.max_current_a),
            gate,
            sim: rig.sim,
            steering,
            path_planner: PathPlanner::from_settings(&config.planning, &config.rig, bounds)?,
            mode: Mode::Idle,
            tracking: TrackingState {
                tracker: Tracker::new(&config.tracker, transform.um_per_px),
                multi: MultiTracker::new(&config.tracker, transform.um_per_px),
                estimator: KalmanEstimator::for_rig(
                    &config.estimator,
                    &config.particle,
                    &config.water,
                    &config.coils,
                ),
                last_frame: None,
                last_detection: None,
                lost_since_s: None,
                lost_message: None,
                particles: Vec::new(),
                forces: ForceSchedule::default(),
                gain: config.identification.enabled.then(|| {
                    crate::control::ForceGainIdentifier::new(
                        &config.identification,
                        config.estimator.drift_sigma_um_s,
                        config.estimator.drift_correlation_s,
                    )
                }),
                gain_last: None,
                speeds_scaled_by: 1.0,
                measured: None,
                monitor: config.identification.mismatch_monitor.then(|| {
                    crate::vision::InnovationMonitor::new(
                        config
                            .identification
                            .monitor_settings(config.control_loop.rate_hz),
                    )
                }),
            },
            scene: SceneState::default(),
            calibration: CalibrationState {
                transform,
                source,
                active: false,
                pending: None,
            },
            timer: TickTimer {
                tick: 0,
                time_s: 0.0,
                captured_unix_ms: 0.0,
                last_arrival_s: None,
                period_stats: PeriodStats::new(nominal_period_s, 300),
                timing: Timing {
                    nominal_period_ms: nominal_period_s * 1e3,
                    ..Timing::default()
                },
            },
            last: SteeringState {
                output: ControlOutput::off(),
                allocation: Allocation::zero(),
                plan_step: None,
            },
            faults: Vec::new(),
            revisions: Revisions::default(),
            events: Vec::new(),
            speed_map: None,
            speed_caps: Vec::new(),
            timing_run: None,
            timing_outcome: None,
            timing_source: "configured",
            config,
        })
    }

    pub fn config(&self) -> &Config {
        &self.config
    }

    /// The safety gate in front of the coils (the API trips it without waiting for a tick).
    pub fn gate(&self) -> SafetyGate {
        self.gate.clone()
    }

    pub fn mode(&self) -> Mode {
        self.mode
    }

    pub fn transform(&self) -> PixelTransform {
        self.calibration.transform
    }

    /// The latest state estimate of the steered bead [um], if any.
    pub fn position_um(&self) -> Option<Vector2<f64>> {
        let t = &self.tracking;
        t.estimator.estimate().map(|e| e.position_um).or_else(|| {
            t.last_detection
                .map(|d| d.position_um(&self.calibration.transform))
        })
    }

    /// Zero the coils now, and with them the force the loop believes acts: the estimator
    /// must predict the bead stopping, not the force from before (else it refuses the
    /// stopped bead as an outlier).
    pub(super) fn coils_off(&mut self) -> Result<(), RigError> {
        self.last.allocation = Allocation::zero();
        self.tracking.forces.stop_now();
        // The schedule forgot what acted before: no frame pair across the stop.
        self.tracking.gain_last = None;
        self.coils.safe_off()
    }

    /// Latch a fault: coils off, mode idle, an event. A fault of a kind already latched only
    /// zeroes the coils again.
    pub fn latch(&mut self, kind: FaultKind, message: impl Into<String>) {
        let _ = self.coils_off();
        // No open-loop excitation outlives a fault.
        self.cancel_timing("a fault was latched");
        self.steering.set_excitation(None);
        if self.faults.iter().any(|f| f.kind == kind) {
            return;
        }
        let fault = Fault {
            kind,
            message: message.into(),
            time_s: self.timer.time_s,
        };
        tracing::warn!(?kind, message = %fault.message, "fault latched: coils off");
        self.events.push(Event::Fault {
            fault: fault.clone(),
        });
        self.faults.push(fault);
        self.change_mode(Mode::Idle);
    }

    pub(super) fn change_mode(&mut self, to: Mode) {
        if self.mode != to {
            self.events.push(Event::ModeChanged {
                from: self.mode,
                to,
                time_s: self.timer.time_s,
            });
            self.mode = to;
            self.revisions.mode += 1;
        }
    }

    /// A resource changed: its revision goes up and clients are told.
    pub(super) fn bump(&mut self, resource: Resource) -> u64 {
        let revision = self.revisions.bump(resource);
        self.events.push(Event::Changed { resource, revision });
        revision
    }

    /// The events since the last tick's outcome (the shell publishes those of its own latches).
    pub fn take_events(&mut self) -> Vec<Event> {
        std::mem::take(&mut self.events)
    }

    // ---- one tick ------------------------------------------------------------------------

    /// One tick with no clock: stage timings read zero. Virtual-time runs and tests.
    pub fn tick(&mut self) -> TickOutcome {
        self.tick_timed(&NoTickClock)
    }

    /// One tick, its stage timings read from `clock`.
    pub fn tick_timed(&mut self, clock: &dyn TickClock) -> TickOutcome {
        let started = clock.monotonic_s();
        let frame = match self.camera.next_frame() {
            Ok(f) => Arc::new(f),
            Err(e) => {
                self.latch(FaultKind::CameraFailed, e.to_string());
                self.timer.tick += 1;
                return self.outcome(None, clock.monotonic_s());
            }
        };
        let arrived = clock.monotonic_s();
        self.timer.captured_unix_ms = clock.unix_ms();
        self.timer.timing.capture_ms = (arrived - started) * 1e3;
        if let Some(prev) = self.timer.last_arrival_s {
            let period = arrived - prev;
            self.timer.period_stats.push(period);
            self.timer.timing.period_ms = period * 1e3;
        }
        self.timer.last_arrival_s = Some(arrived);
        let nominal_s = 1.0 / self.config.control_loop.rate_hz;
        let dt = match self.tracking.last_frame.as_ref() {
            Some(prev) if frame.timestamp_s > prev.timestamp_s => {
                frame.timestamp_s - prev.timestamp_s
            }
            _ => nominal_s,
        };
        self.timer.time_s = frame.timestamp_s;
        self.tracking.last_frame = Some(frame.clone());

        if self.calibration.active {
            // The marker plate is under the microscope: nothing to track, coils off.
            self.last.output = ControlOutput::off();
            self.apply(Allocation::zero());
        } else {
            let mut lap = Lap::new(clock);
            self.track(&frame, dt);
            self.apply_identification();
            self.timer.timing.track_ms = lap.next();
            if self.timer.tick % self.config.control_loop.detect_all_every as u64 == 0 {
                self.detect_all(&frame);
            }
            self.timer.timing.detect_ms = lap.next();
            let mut decision = self.decide(dt);
            self.timing_demand(&mut decision.output.demand);
            self.timer.timing.control_ms = lap.next();
            let step = self.steering.allocate(decision);
            self.timer.timing.allocate_ms = lap.next();
            self.apply(step.allocation);
            self.timing_applied();
            self.timer.timing.apply_ms = lap.next();
        }
        self.timer.timing.processing_ms = (clock.monotonic_s() - arrived) * 1e3;
        self.timer.tick += 1;
        self.outcome(Some(frame), arrived)
    }

    fn outcome(&mut self, frame: Option<Arc<Frame>>, arrived_s: f64) -> TickOutcome {
        let (p50, p99, j99, fps) = self.timer.period_stats.summary();
        let timing = &mut self.timer.timing;
        timing.period_p50_ms = p50;
        timing.period_p99_ms = p99;
        timing.jitter_p99_ms = j99;
        timing.fps = fps;
        TickOutcome {
            telemetry: self.telemetry(),
            frame,
            events: self.take_events(),
            arrived_s,
        }
    }

    /// The steering decision for this tick; a bead lost too long while driving latches a
    /// fault first (never drive blind).
    fn decide(&mut self, dt: f64) -> Decision {
        let time_s = self.timer.time_s;
        let lost_for = self.tracking.lost_since_s.map(|t0| time_s - t0);
        if let Some(lost_for) = lost_for {
            if self.mode.drives() && lost_for >= self.config.control_loop.lost_track_limit_s {
                let message = format!(
                    "bead lost for {lost_for:.2} s: {}",
                    self.tracking.lost_message.clone().unwrap_or_default()
                );
                self.latch(FaultKind::TrackLost, message);
            }
        }
        let bead = match lost_for {
            Some(_) => None,
            None => self.estimate_when_acting().map(|e| BeadState {
                position_um: e.position_um,
                velocity_um_s: e.velocity_um_s,
                drift_um_s: e.unexplained_velocity_um_s,
            }),
        };
        let decision = self.steering.decide(SteeringInput {
            bead,
            mode: self.mode,
            enabled: self.faults.is_empty(),
            obstacles: &self.scene.obstacles,
            time_s,
            dt_s: dt,
        });
        if let Some(e) = &decision.planner_error {
            tracing::warn!(error = %e, "planner refused this tick");
        }
        if decision.plan_step.is_some() {
            self.scene.planned_path_um = self.steering.planner().waypoints().to_vec();
        }
        self.last.output = decision.output;
        self.last.plan_step = decision.plan_step;
        decision
    }

    /// The estimate carried on to when this tick's command will act (the actuation delay
    /// later, with the commands still on their way): the state the command acts on.
    fn estimate_when_acting(&self) -> Option<StateEstimate> {
        let t = &self.tracking;
        let delay = self.config.estimator.actuation_delay_s;
        if delay <= 0.0 {
            return t.estimator.estimate();
        }
        let now = self.timer.time_s;
        let mut ahead = t.estimator.clone();
        t.forces.predict(&mut ahead, now, now + delay).ok()?;
        ahead.estimate()
    }

    /// Apply an allocation through the limit (zero while a fault is latched).
    pub(super) fn apply(&mut self, allocation: Allocation) {
        if let Some((kind, reason)) = self.gate.tripped_as() {
            // Tripped from outside the loop (the API's e-stop, the lease watchdog): latch it
            // here too.
            self.latch(kind, reason);
        }
        let currents = if self.faults.is_empty() {
            allocation.currents
        } else {
            Currents::ZERO
        };
        match self.coils.apply(&currents) {
            Ok(()) => {
                self.last.allocation = allocation;
                let force = if currents == Currents::ZERO {
                    Vector2::zeros()
                } else {
                    allocation.force_n
                };
                let acts_from = self.timer.time_s + self.config.estimator.actuation_delay_s;
                self.tracking.forces.command(acts_from, force);
            }
            Err(RigError::Stopped { reason }) => {
                self.tracking.forces.stop_now();
                self.latch(FaultKind::EmergencyStop, reason);
            }
            Err(e) => {
                self.tracking.forces.stop_now();
                self.latch(FaultKind::CoilDriverFailed, e.to_string());
            }
        }
    }

    /// Zero the coils (shutdown).
    pub fn shutdown(&mut self) {
        self.cancel_timing("shutdown");
        self.steering.set_excitation(None);
        self.change_mode(Mode::Idle);
        if let Err(e) = self.coils_off() {
            tracing::error!(error = %e, "could not zero the coils at shutdown");
        }
    }
}
