//! The control loop's state and one tick of it, single-threaded: the server's loop thread and
//! the experiment suite both drive a [`LoopCore`].
//!
//! One tick: frame -> tracker -> estimator -> controller or planner -> allocation -> limits ->
//! coils, with the time of each stage recorded. Commands are applied between ticks. Faults
//! latch and zero the coils; a lost bead zeroes them at once and latches a fault when it stays
//! lost while driving.

use std::sync::Arc;
use std::time::Instant;

use nalgebra::Vector2;

use super::commands::{Command, CommandError, CostMap, Mode, PlanPreview, PlannerChoice};
use super::safety::{Fault, FaultKind, LimitedCoils};
use super::telemetry::{
    CalibrationInfo, EstimateInfo, Event, FrameInfo, ObstacleInfo, ParticleInfo, PlannerInfo,
    Revisions, Telemetry, Timing, TrackState, TrackingInfo,
};
use super::timing::PeriodStats;
use crate::config::{Config, ControlConfig};
use crate::control::{
    actuate, Allocation, Allocator, ControlInput, ControlOutput, Controller, Demand, ForceMap,
    Goal, MapReach, OptimalAllocator, Path,
};
use crate::frame::Frame;
use crate::geometry::PixelTransform;
use crate::physics::{Currents, FieldModelError, ForceModel};
use crate::planning::{
    CombinedPlanner, GridBounds, Obstacle, PathPlanner, PlanError, PlanOptions, PlanStep,
    PlannerMode, PotentialField,
};
use crate::rig::sim::{Scene, SimFaults, SimHandle};
use crate::rig::{Camera, CoilDriver, RigError};
use crate::vision::marker_calibration::{self, TransformSource};
use crate::vision::{Detection, KalmanEstimator, MarkerCalibration, MultiTracker, Tracker};

/// The hardware the loop owns.
pub struct Rig {
    pub camera: Box<dyn Camera>,
    pub coils: Box<dyn CoilDriver>,
    /// The twin, when the rig is simulated.
    pub sim: Option<SimHandle>,
}

#[derive(Debug, thiserror::Error)]
pub enum LoopError {
    #[error(transparent)]
    Field(#[from] FieldModelError),
    #[error("planning: {0}")]
    Planning(#[from] PlanError),
    #[error("calibration: {0}")]
    Calibration(#[from] marker_calibration::CalibrationError),
}

/// What one tick produced.
pub struct TickOutcome {
    pub telemetry: Telemetry,
    /// The frame, to stream (absent when the camera failed).
    pub frame: Option<Arc<Frame>>,
    pub events: Vec<Event>,
}

pub struct LoopCore {
    config: Config,
    camera: Box<dyn Camera>,
    coils: LimitedCoils,
    sim: Option<SimHandle>,
    model: ForceModel,
    transform: PixelTransform,
    transform_source: TransformSource,
    tracker: Tracker,
    multi: MultiTracker,
    estimator: KalmanEstimator,
    controller: Box<dyn Controller>,
    allocator: Box<dyn Allocator>,
    reach: OptimalAllocator,
    planner: CombinedPlanner,
    path_planner: PathPlanner,
    mode: Mode,
    target_um: Option<Vector2<f64>>,
    waypoints: Path,
    obstacles: Vec<Obstacle>,
    planned_path_um: Vec<Vector2<f64>>,
    faults: Vec<Fault>,
    revisions: Revisions,
    calibrating: bool,
    pending_calibration: Option<MarkerCalibration>,
    tick: u64,
    time_s: f64,
    last_frame: Option<Arc<Frame>>,
    last_frame_at: Option<Instant>,
    captured_unix_ms: f64,
    last_force_n: Vector2<f64>,
    last_detection: Option<Detection>,
    lost_since_s: Option<f64>,
    lost_message: Option<String>,
    overruns: u32,
    period_stats: PeriodStats,
    particles: Vec<ParticleInfo>,
    output: ControlOutput,
    allocation: Allocation,
    plan_step: Option<PlanStep>,
    timing: Timing,
    events: Vec<Event>,
}

fn ms(since: Instant) -> f64 {
    since.elapsed().as_secs_f64() * 1e3
}

fn pair(v: Vector2<f64>) -> [f64; 2] {
    [v.x, v.y]
}

/// The planning grid over what the camera sees through `transform`.
fn camera_bounds(config: &Config, transform: &PixelTransform) -> GridBounds {
    let (lo, hi) = transform.field_of_view_um(config.camera.width_px, config.camera.height_px);
    GridBounds {
        x_min_um: lo.x,
        y_min_um: lo.y,
        x_max_um: hi.x,
        y_max_um: hi.y,
    }
}

impl LoopCore {
    pub fn new(config: Config, rig: Rig) -> Result<LoopCore, LoopError> {
        let model = ForceModel::from_config(&config)?;
        let (transform, transform_source) = marker_calibration::load_transform(&config)?;
        let bounds = camera_bounds(&config, &transform);
        let nominal_period_s = 1.0 / config.control_loop.rate_hz;
        Ok(LoopCore {
            camera: rig.camera,
            coils: LimitedCoils::new(rig.coils, config.coils.max_current_a),
            sim: rig.sim,
            model,
            tracker: Tracker::new(&config.tracker, transform.um_per_px),
            multi: MultiTracker::new(&config.tracker, transform.um_per_px),
            estimator: KalmanEstimator::from_config(&config),
            controller: config.control.build_controller(),
            allocator: config.control.allocator.build(),
            reach: OptimalAllocator::default(),
            planner: CombinedPlanner::new(&config, bounds)?,
            path_planner: PathPlanner::from_config(&config, bounds)?,
            transform,
            transform_source,
            mode: Mode::Idle,
            target_um: None,
            waypoints: Path::default(),
            obstacles: Vec::new(),
            planned_path_um: Vec::new(),
            faults: Vec::new(),
            revisions: Revisions::default(),
            calibrating: false,
            pending_calibration: None,
            tick: 0,
            time_s: 0.0,
            last_frame: None,
            last_frame_at: None,
            captured_unix_ms: 0.0,
            last_force_n: Vector2::zeros(),
            last_detection: None,
            lost_since_s: None,
            lost_message: None,
            overruns: 0,
            period_stats: PeriodStats::new(nominal_period_s, 300),
            particles: Vec::new(),
            output: ControlOutput::off(),
            allocation: Allocation::zero(),
            plan_step: None,
            timing: Timing {
                nominal_period_ms: nominal_period_s * 1e3,
                ..Timing::default()
            },
            events: Vec::new(),
            config,
        })
    }

    pub fn config(&self) -> &Config {
        &self.config
    }

    pub fn mode(&self) -> Mode {
        self.mode
    }

    pub fn sim(&self) -> Option<&SimHandle> {
        self.sim.as_ref()
    }

    pub fn transform(&self) -> PixelTransform {
        self.transform
    }

    /// The latest state estimate of the steered bead [um], if any.
    pub fn position_um(&self) -> Option<Vector2<f64>> {
        self.estimator
            .estimate()
            .map(|e| e.position_um)
            .or_else(|| self.last_detection.map(|d| d.position_um(&self.transform)))
    }

    /// Zero the coils now, and with them the force the loop believes acts: the estimator
    /// must predict the bead stopping, not the force from before (else it refuses the
    /// stopped bead as an outlier).
    fn coils_off(&mut self) -> Result<(), RigError> {
        self.allocation = Allocation::zero();
        self.last_force_n = Vector2::zeros();
        self.coils.safe_off()
    }

    fn latch(&mut self, kind: FaultKind, message: impl Into<String>) {
        let _ = self.coils_off();
        if self.faults.iter().any(|f| f.kind == kind) {
            return;
        }
        let fault = Fault {
            kind,
            message: message.into(),
            time_s: self.time_s,
        };
        tracing::warn!(?kind, message = %fault.message, "fault latched: coils off");
        self.events.push(Event::Fault {
            fault: fault.clone(),
        });
        self.faults.push(fault);
        self.change_mode(Mode::Idle);
    }

    fn change_mode(&mut self, to: Mode) {
        if self.mode != to {
            self.events.push(Event::ModeChanged {
                from: self.mode,
                to,
                time_s: self.time_s,
            });
            self.mode = to;
            self.revisions.mode += 1;
        }
    }

    fn bump(&mut self, resource: &'static str) -> u64 {
        let r = match resource {
            "target" => &mut self.revisions.target,
            "waypoints" => &mut self.revisions.waypoints,
            "obstacles" => &mut self.revisions.obstacles,
            "controller" => &mut self.revisions.controller,
            "mode" => &mut self.revisions.mode,
            "calibration" => &mut self.revisions.calibration,
            _ => &mut self.revisions.particles,
        };
        *r += 1;
        let revision = *r;
        self.events.push(Event::Changed { resource, revision });
        revision
    }

    // ---- one tick ------------------------------------------------------------------------

    pub fn tick(&mut self) -> TickOutcome {
        let started = Instant::now();
        let nominal_s = 1.0 / self.config.control_loop.rate_hz;
        let frame = match self.camera.next_frame() {
            Ok(f) => Arc::new(f),
            Err(e) => {
                self.latch(FaultKind::CameraFailed, e.to_string());
                if started.elapsed().as_secs_f64() < 0.5 * nominal_s {
                    // A camera that fails at once must not spin the loop.
                    std::thread::sleep(std::time::Duration::from_secs_f64(nominal_s));
                }
                self.tick += 1;
                return self.outcome(None);
            }
        };
        let arrived = Instant::now();
        self.captured_unix_ms = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0.0, |d| d.as_secs_f64() * 1e3);
        self.timing.capture_ms = (arrived - started).as_secs_f64() * 1e3;
        if let Some(prev) = self.last_frame_at {
            let period = (arrived - prev).as_secs_f64();
            self.period_stats.push(period);
            self.timing.period_ms = period * 1e3;
        }
        self.last_frame_at = Some(arrived);
        let dt = match self.last_frame.as_ref() {
            Some(prev) if frame.timestamp_s > prev.timestamp_s => {
                frame.timestamp_s - prev.timestamp_s
            }
            _ => nominal_s,
        };
        self.time_s = frame.timestamp_s;
        self.last_frame = Some(frame.clone());

        if self.calibrating {
            // The marker plate is under the microscope: nothing to track, coils off.
            self.output = ControlOutput::off();
            self.apply(Currents::ZERO, Allocation::zero());
        } else {
            let t = Instant::now();
            self.track(&frame, dt);
            self.timing.track_ms = ms(t);
            let t = Instant::now();
            if self.tick % self.config.control_loop.detect_all_every as u64 == 0 {
                self.detect_all(&frame);
            }
            self.timing.detect_ms = ms(t);
            let t = Instant::now();
            let (demand, map) = self.control(dt);
            self.timing.control_ms = ms(t);
            let t = Instant::now();
            let allocation = match &map {
                Some(map) => actuate(&demand, map, self.allocator.as_mut()),
                None => Allocation::zero(),
            };
            self.timing.allocate_ms = ms(t);
            let t = Instant::now();
            self.apply(allocation.currents, allocation);
            self.timing.apply_ms = ms(t);
        }
        let processing_s = arrived.elapsed().as_secs_f64();
        self.timing.processing_ms = processing_s * 1e3;
        if processing_s > self.config.control_loop.overrun_factor * nominal_s {
            self.overruns += 1;
            if self.overruns >= self.config.control_loop.overrun_limit {
                let message = format!(
                    "processing took {:.1} ms, more than {} x the {:.1} ms period, {} ticks in a row",
                    processing_s * 1e3,
                    self.config.control_loop.overrun_factor,
                    nominal_s * 1e3,
                    self.overruns
                );
                self.latch(FaultKind::LoopOverrun, message);
            }
        } else {
            self.overruns = 0;
        }
        self.tick += 1;
        self.outcome(Some(frame))
    }

    fn outcome(&mut self, frame: Option<Arc<Frame>>) -> TickOutcome {
        let (p50, p99, j99, fps) = self.period_stats.summary();
        self.timing.period_p50_ms = p50;
        self.timing.period_p99_ms = p99;
        self.timing.jitter_p99_ms = j99;
        self.timing.fps = fps;
        TickOutcome {
            telemetry: self.telemetry(),
            frame,
            events: std::mem::take(&mut self.events),
        }
    }

    fn track(&mut self, frame: &Frame, dt: f64) {
        let prediction_px = self
            .estimator
            .predicted_position_um(self.last_force_n, dt)
            .map(|p| self.transform.rig_to_px(p));
        let _ = self.estimator.predict(self.last_force_n, dt);
        let found = match self.tracker.update(frame, prediction_px) {
            Err(crate::vision::TrackLost::NoStart) => self.tracker.acquire(frame, None),
            other => other,
        };
        match found {
            Ok(detection) => {
                let z = detection.position_um(&self.transform);
                let sigma = detection.sigma_um(&self.transform).max(1e-3);
                match self.estimator.update(z, sigma) {
                    Ok(_) => {
                        if self.lost_since_s.take().is_some() {
                            self.events.push(Event::TrackRecovered {
                                time_s: self.time_s,
                            });
                        }
                        self.lost_message = None;
                        self.last_detection = Some(detection);
                    }
                    Err(e) => self.lose(e.to_string()),
                }
            }
            Err(lost) => self.lose(lost.to_string()),
        }
    }

    fn lose(&mut self, message: String) {
        if self.lost_since_s.is_none() {
            self.lost_since_s = Some(self.time_s);
            self.events.push(Event::TrackLost {
                time_s: self.time_s,
                message: message.clone(),
            });
        }
        self.lost_message = Some(message);
    }

    fn detect_all(&mut self, frame: &Frame) {
        let Ok(tracks) = self.multi.update(frame) else {
            return;
        };
        let steered = self.last_detection.filter(|_| self.lost_since_s.is_none());
        self.particles = tracks
            .iter()
            .filter(|t| t.misses == 0)
            .map(|t| {
                let d = t.detection;
                let p = d.position_um(&self.transform);
                ParticleInfo {
                    id: t.id,
                    x_px: d.x_px,
                    y_px: d.y_px,
                    radius_px: d.radius_px,
                    x_um: p.x,
                    y_um: p.y,
                    steered: steered
                        .is_some_and(|s| (s.position_px() - d.position_px()).norm() < 3.0),
                }
            })
            .collect();
    }

    /// The demand for this tick, and the force map at the bead.
    fn control(&mut self, dt: f64) -> (Demand, Option<ForceMap>) {
        self.plan_step = None;
        let lost_for = self.lost_since_s.map(|t0| self.time_s - t0);
        if let Some(lost_for) = lost_for {
            if self.mode.drives() && lost_for >= self.config.control_loop.lost_track_limit_s {
                let message = format!(
                    "bead lost for {lost_for:.2} s: {}",
                    self.lost_message.clone().unwrap_or_default()
                );
                self.latch(FaultKind::TrackLost, message);
            }
            // Never drive blind.
            self.output = ControlOutput::off();
            return (Demand::Off, None);
        }
        let Some(estimate) = self.estimator.estimate() else {
            self.output = ControlOutput::off();
            return (Demand::Off, None);
        };
        let map = ForceMap::at(
            &self.model,
            estimate.position_um,
            self.config.coils.max_current_a,
        );
        if !self.faults.is_empty() || !self.mode.drives() {
            self.output = ControlOutput::off();
            return (Demand::Off, Some(map));
        }
        match self.mode {
            Mode::Hold | Mode::Follow => {
                let mut reach = MapReach {
                    map: &map,
                    solver: &mut self.reach,
                };
                let mut input = ControlInput {
                    time_s: self.time_s,
                    dt_s: dt,
                    position_um: estimate.position_um,
                    velocity_um_s: estimate.velocity_um_s,
                    drift_um_s: estimate.unexplained_velocity_um_s,
                    reach: &mut reach,
                };
                self.output = self.controller.update(&mut input);
                (self.output.demand, Some(map))
            }
            Mode::Potential | Mode::Combined => {
                match self
                    .planner
                    .update(estimate.position_um, &self.obstacles, self.time_s)
                {
                    Ok(step) => {
                        self.planned_path_um = self.planner.waypoints().to_vec();
                        let n = step.request.norm();
                        let demand = if n > 0.0 {
                            Demand::Direction {
                                direction: step.request / n,
                                fraction: n.min(1.0),
                            }
                        } else {
                            Demand::Off
                        };
                        self.output = ControlOutput {
                            demand,
                            setpoint_um: step.target_um,
                            segment: step.waypoint_index,
                            cross_track_um: None,
                            finished: step.status == crate::planning::StepStatus::Arrived,
                        };
                        self.plan_step = Some(step);
                        (demand, Some(map))
                    }
                    Err(e) => {
                        tracing::warn!(error = %e, "planner refused this tick");
                        self.output = ControlOutput::off();
                        (Demand::Off, Some(map))
                    }
                }
            }
            Mode::Idle => (Demand::Off, Some(map)),
        }
    }

    fn apply(&mut self, currents: Currents, allocation: Allocation) {
        let currents = if self.faults.is_empty() {
            currents
        } else {
            Currents::ZERO
        };
        match self.coils.apply(&currents) {
            Ok(()) => {
                self.allocation = allocation;
                self.last_force_n = if currents == Currents::ZERO {
                    Vector2::zeros()
                } else {
                    allocation.force_n
                };
            }
            Err(e) => {
                self.last_force_n = Vector2::zeros();
                self.latch(FaultKind::CoilDriverFailed, e.to_string());
            }
        }
    }

    // ---- commands ------------------------------------------------------------------------

    /// Apply a command and send its reply. `Shutdown` is the caller's business.
    pub fn handle(&mut self, command: Command) {
        match command {
            Command::SetTarget { target_um, reply } => {
                let _ = reply.send(self.set_target(target_um));
            }
            Command::EditWaypoints {
                edit,
                closed,
                reply,
            } => {
                let result = edit
                    .applied(&self.waypoints.waypoints_um, "waypoints")
                    .and_then(|list| {
                        self.set_waypoints(list, closed.unwrap_or(self.waypoints.closed))
                    });
                let _ = reply.send(result);
            }
            Command::EditObstacles { edit, reply } => {
                let result = edit
                    .applied(&self.obstacles, "obstacles")
                    .and_then(|list| self.set_obstacles(list));
                let _ = reply.send(result);
            }
            Command::Plan { planner, reply } => {
                let _ = reply.send(self.plan(planner));
            }
            Command::CostMap { reply } => {
                let _ = reply.send(self.cost_map());
            }
            Command::SetController { control, reply } => {
                let _ = reply.send(self.set_control(control));
            }
            Command::SetMode { mode, reply } => {
                let _ = reply.send(self.set_mode(mode));
            }
            Command::HoldHere { reply } => {
                let _ = reply.send(self.hold_here());
            }
            Command::SelectParticle { id, reply } => {
                let _ = reply.send(self.select_particle(id));
            }
            Command::EmergencyStop { reason, reply } => {
                self.emergency_stop(&reason);
                let _ = reply.send(Ok(()));
            }
            Command::Reset { reply } => {
                self.reset();
                let _ = reply.send(Ok(()));
            }
            Command::OperatorLost { who } => {
                if self.mode.drives() {
                    self.latch(
                        FaultKind::OperatorLost,
                        format!("no heartbeat from the operator holding the lease ({who})"),
                    );
                }
            }
            Command::StartCalibration { reply } => {
                let _ = reply.send(self.start_calibration());
            }
            Command::SubmitCalibration {
                centre_click_px,
                right_click_px,
                reply,
            } => {
                let _ = reply.send(self.submit_calibration(centre_click_px, right_click_px));
            }
            Command::AcceptCalibration { reply } => {
                let _ = reply.send(self.accept_calibration());
            }
            Command::CancelCalibration { reply } => {
                self.end_calibration();
                let _ = reply.send(Ok(()));
            }
            Command::SimFaults { faults, reply } => {
                let _ = reply.send(self.set_sim_faults(faults));
            }
            Command::Shutdown => {}
        }
    }

    fn check_point(&self, field: &str, p: Vector2<f64>) -> Result<(), CommandError> {
        let half = self.config.rig.reservoir_width_um * 0.5;
        if !(p.x.is_finite() && p.y.is_finite()) {
            return Err(CommandError::invalid(
                field,
                format!("({}, {}) um is not a finite point", p.x, p.y),
            ));
        }
        if p.x.abs() > half || p.y.abs() > half {
            return Err(CommandError::invalid(
                field,
                format!(
                    "({}, {}) um is outside the reservoir (|x|, |y| <= {half} um)",
                    p.x, p.y
                ),
            ));
        }
        Ok(())
    }

    pub fn set_target(&mut self, target_um: Option<Vector2<f64>>) -> Result<u64, CommandError> {
        if let Some(t) = target_um {
            self.check_point("target", t)?;
        }
        self.target_um = target_um;
        match (self.mode, target_um) {
            (Mode::Hold, Some(t)) => self.controller.set_goal(Goal::Hold { target_um: t }),
            (Mode::Potential | Mode::Combined, Some(t)) => {
                self.planner
                    .set_goal(t)
                    .map_err(|e| CommandError::invalid("target", e.to_string()))?;
            }
            (Mode::Hold | Mode::Potential | Mode::Combined, None) => self.change_mode(Mode::Idle),
            _ => {}
        }
        Ok(self.bump("target"))
    }

    pub fn set_waypoints(
        &mut self,
        waypoints_um: Vec<Vector2<f64>>,
        closed: bool,
    ) -> Result<u64, CommandError> {
        for (k, p) in waypoints_um.iter().enumerate() {
            self.check_point(&format!("waypoints[{k}]"), *p)?;
        }
        self.waypoints = Path::new(waypoints_um, closed);
        if self.mode == Mode::Follow {
            if self.waypoints.waypoints_um.is_empty() {
                self.change_mode(Mode::Idle);
            } else {
                self.controller.set_goal(Goal::Follow {
                    path: self.waypoints.clone(),
                });
            }
        }
        Ok(self.bump("waypoints"))
    }

    pub fn set_obstacles(&mut self, obstacles: Vec<Obstacle>) -> Result<u64, CommandError> {
        crate::planning::validate_obstacles(&obstacles, &self.path_planner.limits())
            .map_err(|e| CommandError::invalid("obstacles", e.to_string()))?;
        self.obstacles = obstacles;
        Ok(self.bump("obstacles"))
    }

    pub fn cost_map(&mut self) -> Result<CostMap, CommandError> {
        self.path_planner
            .set_obstacles(&self.obstacles, self.time_s)
            .map_err(|e| CommandError::invalid("obstacles", e.to_string()))?;
        let grid = self.path_planner.grid();
        let (w, h) = (grid.width_cells(), grid.height_cells());
        let b = grid.bounds();
        let map = self.path_planner.map();
        let mut weights = Vec::with_capacity((w * h) as usize);
        for j in 0..h {
            for i in 0..w {
                weights.push(
                    map.weight(crate::planning::Cell::new(i, j))
                        .map_or(-1, i16::from),
                );
            }
        }
        Ok(CostMap {
            width_cells: w,
            height_cells: h,
            x_min_um: b.x_min_um,
            y_min_um: b.y_min_um,
            x_max_um: b.x_max_um,
            y_max_um: b.y_max_um,
            weights,
            max_weight: self.config.planning.max_weight,
        })
    }

    pub fn set_control(&mut self, control: ControlConfig) -> Result<u64, CommandError> {
        control
            .validate()
            .map_err(|(key, message)| CommandError::invalid(key, message))?;
        let kind_changed = control.controller != self.config.control.controller;
        if control.allocator != self.config.control.allocator {
            self.allocator = control.allocator.build();
        }
        let goal = self.controller.goal().clone();
        self.controller = control.build_controller();
        self.controller.set_goal(goal);
        if kind_changed {
            tracing::info!(controller = ?control.controller, "controller changed");
        }
        self.config.control = control;
        Ok(self.bump("controller"))
    }

    /// Driving needs no latched fault and no calibration in progress.
    fn may_drive(&self) -> Result<(), CommandError> {
        if let Some(f) = self.faults.first() {
            return Err(CommandError::conflict(format!(
                "a fault is latched ({:?}: {}): reset it first",
                f.kind, f.message
            )));
        }
        if self.calibrating {
            return Err(CommandError::conflict(
                "calibration is in progress: accept or cancel it first",
            ));
        }
        Ok(())
    }

    pub fn set_mode(&mut self, mode: Mode) -> Result<u64, CommandError> {
        if mode.drives() {
            self.may_drive()?;
        }
        match mode {
            Mode::Idle => {}
            Mode::Hold => {
                let t = self
                    .target_um
                    .ok_or_else(|| CommandError::conflict("no target set: PUT target first"))?;
                self.controller.set_goal(Goal::Hold { target_um: t });
            }
            Mode::Follow => {
                if self.waypoints.waypoints_um.is_empty() {
                    return Err(CommandError::conflict(
                        "no waypoints: add waypoints or plan a path first",
                    ));
                }
                self.controller.set_goal(Goal::Follow {
                    path: self.waypoints.clone(),
                });
            }
            Mode::Potential | Mode::Combined => {
                let t = self
                    .target_um
                    .ok_or_else(|| CommandError::conflict("no target set: PUT target first"))?;
                let mut config = self.config.clone();
                config.planning.mode = if mode == Mode::Potential {
                    PlannerMode::Potential
                } else {
                    PlannerMode::Combined
                };
                let bounds = camera_bounds(&self.config, &self.transform);
                let mut planner = CombinedPlanner::new(&config, bounds)
                    .map_err(|e| CommandError::conflict(e.to_string()))?;
                planner
                    .set_goal(t)
                    .map_err(|e| CommandError::invalid("target", e.to_string()))?;
                self.planner = planner;
            }
        }
        self.allocator.reset();
        self.change_mode(mode);
        Ok(self.revisions.mode)
    }

    /// Stop moving: hold the bead at its current estimate. The target, the waypoints and the
    /// obstacles stay, so Go resumes; the hold point is the telemetry's `setpoint_um`.
    pub fn hold_here(&mut self) -> Result<u64, CommandError> {
        self.may_drive()?;
        let here = self.position_um().ok_or_else(|| {
            CommandError::conflict("the bead is not tracked: select a particle first")
        })?;
        self.controller.set_goal(Goal::Hold { target_um: here });
        self.allocator.reset();
        self.change_mode(Mode::Hold);
        Ok(self.revisions.mode)
    }

    pub fn select_particle(&mut self, id: u32) -> Result<u64, CommandError> {
        let particle = self
            .particles
            .iter()
            .find(|p| p.id == id)
            .copied()
            .ok_or_else(|| CommandError::NotFound {
                message: format!("no particle with id {id} in the last frame"),
            })?;
        self.tracker.start_at(particle.x_px, particle.y_px);
        self.estimator.reset();
        self.last_detection = None;
        self.lost_since_s = None;
        self.allocator.reset();
        Ok(self.bump("particles"))
    }

    pub fn emergency_stop(&mut self, reason: &str) {
        let reason = if reason.trim().is_empty() {
            "emergency stop"
        } else {
            reason
        };
        self.latch(FaultKind::EmergencyStop, reason.to_string());
    }

    pub fn reset(&mut self) {
        if !self.faults.is_empty() {
            self.faults.clear();
            self.overruns = 0;
            self.events.push(Event::FaultsCleared {
                time_s: self.time_s,
            });
            tracing::info!("faults reset");
        }
        self.change_mode(Mode::Idle);
        self.allocator.reset();
    }

    pub fn plan(&mut self, planner: PlannerChoice) -> Result<PlanPreview, CommandError> {
        let from = self.position_um().ok_or_else(|| {
            CommandError::conflict("the bead is not tracked: select a particle first")
        })?;
        let to = self
            .target_um
            .ok_or_else(|| CommandError::conflict("no target set: PUT target first"))?;
        let started = Instant::now();
        let preview = match planner {
            PlannerChoice::Astar | PlannerChoice::Combined => {
                self.path_planner
                    .set_obstacles(&self.obstacles, self.time_s)
                    .map_err(|e| CommandError::invalid("obstacles", e.to_string()))?;
                let options = PlanOptions {
                    heuristic: self.config.planning.heuristic,
                    smoothing: self.config.planning.smoothing,
                };
                let plan = self
                    .path_planner
                    .plan(from, to, options)
                    .map_err(|e| CommandError::conflict(e.to_string()))?;
                self.planned_path_um = plan.waypoints_um.clone();
                let mut revision = self.revisions.waypoints;
                if planner == PlannerChoice::Astar {
                    revision = self.set_waypoints(plan.waypoints_um.clone(), false)?;
                }
                PlanPreview {
                    planner,
                    path_um: plan.waypoints_um.iter().map(|p| pair(*p)).collect(),
                    cost: Some(plan.cost),
                    expanded: Some(plan.expanded),
                    stuck: false,
                    duration_ms: ms(started),
                    waypoints_revision: revision,
                }
            }
            PlannerChoice::Potential => {
                let (path, stuck) = self.potential_streamline(from, to);
                self.planned_path_um = path.clone();
                PlanPreview {
                    planner,
                    path_um: path.iter().map(|p| pair(*p)).collect(),
                    cost: None,
                    expanded: None,
                    stuck,
                    duration_ms: ms(started),
                    waypoints_revision: self.revisions.waypoints,
                }
            }
        };
        Ok(preview)
    }

    /// Where the potential field alone leads from `from` (10 um steps along the request), and
    /// whether it stalls in a local minimum before the target (thesis Fig. 14).
    fn potential_streamline(
        &self,
        from: Vector2<f64>,
        to: Vector2<f64>,
    ) -> (Vec<Vector2<f64>>, bool) {
        let field = PotentialField::from_config(&self.config.planning);
        let circles: Vec<_> = self.obstacles.iter().map(|o| o.at(self.time_s)).collect();
        let step_um = 10.0;
        let mut p = from;
        let mut path = vec![p];
        for _ in 0..2000 {
            if (to - p).norm() <= self.config.planning.arrival_radius_um.max(step_um) {
                path.push(to);
                return (path, false);
            }
            let r = field.evaluate(p, to, &circles);
            if r.in_equilibrium || r.request.norm() < 1e-6 {
                return (path, true);
            }
            p += r.request.normalize() * step_um;
            if path.len() > 20 && (p - path[path.len() - 20]).norm() < 2.0 * step_um {
                // Circling in place: a local minimum.
                return (path, true);
            }
            path.push(p);
        }
        (path, true)
    }

    pub fn start_calibration(&mut self) -> Result<(), CommandError> {
        self.change_mode(Mode::Idle);
        self.output = ControlOutput::off();
        let _ = self.coils_off();
        if let Some(sim) = &self.sim {
            sim.set_scene(Scene::MarkerPlate);
        }
        self.calibrating = true;
        self.pending_calibration = None;
        self.bump("calibration");
        Ok(())
    }

    pub fn submit_calibration(
        &mut self,
        centre: Vector2<f64>,
        right: Vector2<f64>,
    ) -> Result<MarkerCalibration, CommandError> {
        if !self.calibrating {
            return Err(CommandError::conflict(
                "start the calibration first (the marker plate must be in view)",
            ));
        }
        let frame = self
            .last_frame
            .clone()
            .ok_or_else(|| CommandError::conflict("no frame yet"))?;
        let result = marker_calibration::calibrate(
            &frame,
            centre,
            right,
            &self.config.calibration,
            &self.config.tracker,
            self.config.camera.nominal_um_per_px,
        )
        .map_err(|e| CommandError::invalid("clicks", e.to_string()))?;
        self.pending_calibration = Some(result);
        self.bump("calibration");
        Ok(result)
    }

    pub fn accept_calibration(&mut self) -> Result<u64, CommandError> {
        let pending = self.pending_calibration.ok_or_else(|| {
            CommandError::conflict("no calibration result to accept: submit the two clicks first")
        })?;
        let path = marker_calibration::calibration_path(&self.config);
        marker_calibration::save(&path, &pending).map_err(|e| CommandError::Unavailable {
            message: format!("could not save the calibration: {e}"),
        })?;
        self.transform = pending.transform;
        self.transform_source = TransformSource::Calibrated(path);
        let bounds = camera_bounds(&self.config, &self.transform);
        self.tracker = Tracker::new(&self.config.tracker, self.transform.um_per_px);
        self.multi = MultiTracker::new(&self.config.tracker, self.transform.um_per_px);
        self.estimator.reset();
        self.last_detection = None;
        if let Ok(p) = CombinedPlanner::new(&self.config, bounds) {
            self.planner = p;
        }
        if let Ok(p) = PathPlanner::from_config(&self.config, bounds) {
            self.path_planner = p;
        }
        self.end_calibration();
        Ok(self.bump("calibration"))
    }

    fn end_calibration(&mut self) {
        if let Some(sim) = &self.sim {
            sim.set_scene(Scene::Particles);
        }
        if self.calibrating {
            self.calibrating = false;
            self.pending_calibration = None;
            self.bump("calibration");
        }
    }

    pub fn set_sim_faults(&mut self, faults: SimFaults) -> Result<(), CommandError> {
        match &self.sim {
            Some(sim) => {
                sim.set_faults(faults);
                Ok(())
            }
            None => Err(CommandError::Unavailable {
                message: "fault injection is for the digital twin only".into(),
            }),
        }
    }

    /// Zero the coils (shutdown).
    pub fn shutdown(&mut self) {
        self.change_mode(Mode::Idle);
        if let Err(e) = self.coils_off() {
            tracing::error!(error = %e, "could not zero the coils at shutdown");
        }
    }

    // ---- telemetry -------------------------------------------------------------------------

    pub fn telemetry(&self) -> Telemetry {
        let estimate = self.estimator.estimate().map(|e| EstimateInfo {
            x_um: e.position_um.x,
            y_um: e.position_um.y,
            vx_um_s: e.velocity_um_s.x,
            vy_um_s: e.velocity_um_s.y,
            sigma_um: e.position_cov_um2.diagonal().max().max(0.0).sqrt(),
            drift_x_um_s: e.unexplained_velocity_um_s.x,
            drift_y_um_s: e.unexplained_velocity_um_s.y,
        });
        let state = if self.calibrating {
            TrackState::Calibrating
        } else if self.lost_since_s.is_some() {
            TrackState::Lost
        } else if self.last_detection.is_some() {
            TrackState::Tracking
        } else {
            TrackState::Searching
        };
        let d = self.last_detection;
        let frame = self.last_frame.as_ref();
        Telemetry {
            tick: self.tick,
            time_s: self.time_s,
            simulated: self.sim.is_some(),
            frame: FrameInfo {
                seq: frame.map_or(0, |f| f.seq),
                timestamp_s: frame.map_or(0.0, |f| f.timestamp_s),
                captured_unix_ms: self.captured_unix_ms,
                width: frame.map_or(self.config.camera.width_px, |f| f.width),
                height: frame.map_or(self.config.camera.height_px, |f| f.height),
            },
            mode: self.mode,
            faults: self.faults.clone(),
            tracking: TrackingInfo {
                state,
                x_px: d.map(|d| d.x_px),
                y_px: d.map(|d| d.y_px),
                radius_px: d.map(|d| d.radius_px),
                err_px: d.map(|d| d.err_px),
                lost_for_s: self.lost_since_s.map_or(0.0, |t| self.time_s - t),
                message: self.lost_message.clone(),
            },
            estimate,
            particles: self.particles.clone(),
            target_um: self.target_um.map(pair),
            waypoints_um: self
                .waypoints
                .waypoints_um
                .iter()
                .map(|p| pair(*p))
                .collect(),
            waypoints_closed: self.waypoints.closed,
            planned_path_um: self.planned_path_um.iter().map(|p| pair(*p)).collect(),
            segment: self.output.segment,
            cross_track_um: self.output.cross_track_um,
            setpoint_um: self.output.setpoint_um.map(pair),
            obstacles: self
                .obstacles
                .iter()
                .map(|o| {
                    let c = o.at(self.time_s);
                    ObstacleInfo {
                        x_um: c.x_um,
                        y_um: c.y_um,
                        radius_um: c.radius_um,
                        boundary_um: c.boundary_um,
                        moving: o.motion != crate::planning::ObstacleMotion::Static,
                        base_x_um: o.x_um,
                        base_y_um: o.y_um,
                        motion: o.motion,
                    }
                })
                .collect(),
            planner: self.plan_step.map(|s| PlannerInfo {
                status: s.status,
                sub_target_um: s.target_um.map(pair),
                local_minimum: s.local_minimum,
                stuck: s.stuck,
                escaping: s.escaping,
                replanned: s.replanned,
            }),
            demand: self.output.demand,
            currents_a: self.coils.applied().0,
            max_current_a: self.coils.limit_a(),
            force_request_n: pair(self.allocation.requested_n),
            force_n: pair(self.allocation.force_n),
            saturated: self.allocation.saturated,
            control: self.config.control.clone(),
            timing: self.timing,
            revisions: self.revisions,
            calibration: CalibrationInfo {
                transform: self.transform,
                source: match self.transform_source {
                    TransformSource::Calibrated(_) => "calibrated",
                    TransformSource::Nominal => "nominal",
                },
                active: self.calibrating,
                pending: self.pending_calibration,
            },
            truth: self.sim.as_ref().map(|s| s.beads()),
        }
    }
}
