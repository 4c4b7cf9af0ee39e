//! Identifying the actuation delay and the exposure in the tick (issue 26, item 2;
//! [`crate::control::timing_identification`]).
//!
//! A run commands the excitation pattern open loop (doublets of a small velocity through the
//! water, so the bead comes back to where it started), keeps each accepted measurement and
//! each command with the frame timestamp it was computed at, and at the end fits the delay and
//! the exposure to the response. What it finds is set in the estimator (`estimator.
//! actuation_delay_s`, `exposure_s`) and the follower's reaction time (changed by as much as
//! the delay), and reported in telemetry (`timing_identification`) and as an event; the caller
//! saves it beside the camera calibration (file I/O is the edge's).
//!
//! Open loop on purpose: feedback would correlate the commands with the tracker's noise and
//! bias the fit. The run is short (`identification.timing_duration_s`) and slow
//! (`timing_speed_um_s`); a fault, the tracker losing the bead, and any command (a stop, a mode,
//! the lease released, the operator lost, a calibration) end it, and the loop stays idle after
//! it. The fit runs off the loop's thread with the coils at zero.

use nalgebra::Vector2;

use super::commands::{CommandError, Mode};
use super::loop_core::LoopCore;
use super::telemetry::{Event, TimingIdentificationInfo};
use crate::control::timing_identification::{
    excitation_pattern, fit_timing, TimingCommand, TimingFit, TimingFrame, TimingSearch,
};
use crate::control::Demand;

/// A timing identification under way.
pub(crate) struct TimingRun {
    /// The unit direction to command at each frame of the run.
    pattern: Vec<Vector2<f64>>,
    /// Frames commanded so far.
    next: usize,
    frames: Vec<TimingFrame>,
    commands: Vec<TimingCommand>,
    /// The fit, running off the loop's thread once the pattern is done (the coils at zero).
    fitting: Option<std::sync::mpsc::Receiver<Result<TimingFit, String>>>,
    /// The last measurement's timestamp, to keep each frame once.
    last_frame_s: Option<f64>,
    /// Since when the tracker has found nothing [s].
    missing_since_s: Option<f64>,
}

/// The tracker finding nothing this long ends a run: the bead is not where it was driven.
const MISSING_LIMIT_S: f64 = 0.3;

/// The last run's result, for telemetry.
#[derive(Clone, Debug, PartialEq)]
pub(crate) enum TimingOutcome {
    Done(TimingFit),
    Failed(String),
}

impl LoopCore {
    /// Start a timing identification: the bead must be tracked and no fault latched.
    pub fn start_timing_identification(&mut self) -> Result<(), CommandError> {
        if !self.faults.is_empty() {
            return Err(CommandError::conflict(
                "timing identification: clear the latched fault first",
            ));
        }
        if self.calibration.active {
            return Err(CommandError::conflict(
                "timing identification: the marker plate is under the microscope",
            ));
        }
        if self.tracking.measured.is_none() {
            return Err(CommandError::conflict(
                "timing identification: no bead is tracked; select one first",
            ));
        }
        if self.timing_run.is_some() {
            return Err(CommandError::conflict(
                "timing identification: one is already running",
            ));
        }
        let c = &self.config.identification;
        let rate = self.config.control_loop.rate_hz;
        let frames = (c.timing_duration_s * rate).ceil() as usize;
        let lead = (0.2 * rate).ceil() as usize;
        // Each half of a doublet at least 50 ms and two frames long.
        let hold = ((0.05 * rate).ceil() as usize).max(2);
        self.timing_run = Some(TimingRun {
            pattern: excitation_pattern(frames, lead, hold, self.timer.tick.max(1)),
            next: 0,
            frames: Vec::with_capacity(frames),
            commands: Vec::with_capacity(frames),
            fitting: None,
            last_frame_s: None,
            missing_since_s: None,
        });
        self.timing_outcome = None;
        // The controller and the planners rest while the pattern drives the coils.
        self.change_mode(Mode::Idle);
        Ok(())
    }

    /// While a run is under way, this tick's demand is the pattern's (open loop); a fault, or
    /// the tracker finding nothing for [`MISSING_LIMIT_S`], ends the run. The response is the
    /// tracker's own positions, whether or not the estimator took them (a wrong delay is what
    /// makes it refuse them).
    pub(super) fn timing_demand(&mut self, demand: &mut Demand) {
        let Some(run) = self.timing_run.as_mut() else {
            return;
        };
        if let Some(fitting) = &run.fitting {
            // The pattern is done: the coils stay at zero until the fit answers.
            *demand = Demand::Off;
            match fitting.try_recv() {
                Ok(result) => self.end_timing(result),
                Err(std::sync::mpsc::TryRecvError::Empty) => {}
                Err(std::sync::mpsc::TryRecvError::Disconnected) => {
                    self.end_timing(Err("timing identification: the fit stopped".into()))
                }
            }
            return;
        }
        let now = self.timer.time_s;
        match self.tracking.measured {
            Some((t, z)) if t == now => {
                run.missing_since_s = None;
                if run.last_frame_s.is_none_or(|last| t > last) {
                    run.last_frame_s = Some(t);
                    run.frames.push(TimingFrame { t_s: t, z_um: z });
                }
            }
            _ => {
                run.missing_since_s.get_or_insert(now);
            }
        }
        let missing = run
            .missing_since_s
            .is_some_and(|t0| now - t0 >= MISSING_LIMIT_S);
        if !self.faults.is_empty() || missing {
            let why = if self.faults.is_empty() {
                "the tracker lost the bead"
            } else {
                "a fault was latched"
            };
            self.end_timing(Err(format!("timing identification stopped: {why}")));
            return;
        }
        let speed = self.config.identification.timing_speed_um_s;
        let u = run.pattern.get(run.next).copied().unwrap_or_default();
        *demand = if u.norm() > 0.0 {
            Demand::Velocity {
                through_water_um_s: u * speed,
            }
        } else {
            Demand::Off
        };
    }

    /// After the coils took this tick's command: keep it, and finish when the pattern is done.
    pub(super) fn timing_applied(&mut self) {
        let drag = self.tracking.estimator.drag_n_s_per_m();
        let force = self.last.allocation.force_n;
        let time_s = self.timer.time_s;
        let Some(run) = self.timing_run.as_mut() else {
            return;
        };
        if run.fitting.is_some() {
            return;
        }
        run.commands.push(TimingCommand {
            t_s: time_s,
            u_um_s: force / drag * 1e6,
        });
        run.next += 1;
        if run.next < run.pattern.len() {
            return;
        }
        let e = &self.config.estimator;
        let rate = self.config.control_loop.rate_hz;
        let search = TimingSearch {
            max_delay_s: 3.0 / rate + 0.02,
            max_exposure_s: (1.0 / rate).min(0.05),
            input_lag_s: self.tracking.estimator.input_lag_s(),
            configured_exposure_s: e.exposure_s,
            exposure_tolerance_s: self.config.identification.timing_exposure_tolerance_s,
            delay_tolerance_s: self.config.identification.timing_delay_tolerance_s,
        };
        // The search takes a good part of a second: off the loop's thread, the coils at zero
        // (the pattern ends with `lead` frames of none) until it answers.
        let told = Some((e.actuation_delay_s, e.exposure_s));
        let (frames, commands) = (
            std::mem::take(&mut run.frames),
            std::mem::take(&mut run.commands),
        );
        let (tx, rx) = std::sync::mpsc::channel();
        let spawned = std::thread::Builder::new()
            .name("timing-fit".into())
            .spawn(move || {
                let fit = fit_timing(&frames, &commands, &search, told).map_err(|e| e.to_string());
                let _ = tx.send(fit);
            });
        match spawned {
            Ok(_) => run.fitting = Some(rx),
            Err(e) => self.end_timing(Err(format!(
                "timing identification: no thread for the fit: {e}"
            ))),
        }
    }

    /// A command or a fault came while a run was under way: it ends, failed, and the mode stays
    /// what the command made it (idle with the run). Nothing drives open loop past it.
    pub(super) fn cancel_timing(&mut self, reason: &str) {
        if self.timing_run.is_some() {
            self.end_timing(Err(format!(
                "timing identification stopped: {reason} came first"
            )));
        }
    }

    /// End the run with its result: apply a fit and tell. The mode stays idle: the operator
    /// holds or goes again (a mode that drives is never resumed by itself).
    fn end_timing(&mut self, result: Result<TimingFit, String>) {
        if self.timing_run.take().is_none() {
            return;
        }
        let time_s = self.timer.time_s;
        match result {
            Ok(fit) => {
                // An exposure the response could not tell is the one configured then, not a
                // finding: only the delay is applied.
                let exposure = if fit.exposure_refused.is_none() {
                    fit.exposure_s
                } else {
                    self.config.estimator.exposure_s
                };
                self.apply_timing(fit.delay_s, exposure);
                self.events.push(Event::TimingIdentified {
                    time_s,
                    delay_s: fit.delay_s,
                    delay_interval_s: fit.delay_interval_s,
                    exposure_s: exposure,
                    exposure_identified: fit.exposure_refused.is_none(),
                    rms_residual_um: fit.rms_residual_um,
                });
                self.timing_outcome = Some(TimingOutcome::Done(fit));
            }
            Err(message) => {
                self.events.push(Event::TimingFailed {
                    time_s,
                    message: message.clone(),
                });
                self.timing_outcome = Some(TimingOutcome::Failed(message));
            }
        }
    }

    /// Use this delay and exposure from now on: the estimator starts again with them (its drift
    /// bandwidth bound with them), the follower's reaction time moves with the delay, and the
    /// rate schedule's gains follow it.
    pub fn apply_timing(&mut self, delay_s: f64, exposure_s: f64) {
        let before = self.config.estimator.actuation_delay_s;
        self.config.estimator.actuation_delay_s = delay_s;
        self.config.estimator.exposure_s = exposure_s;
        let follower = &mut self.config.control.follower;
        follower.reaction_s = (follower.reaction_s + delay_s - before).max(0.0);
        self.steering
            .replace_controller(self.config.control.build_controller());
        // The rate schedule closes its loops through the delay found.
        self.steering.set_actuation_delay(Some(delay_s));
        // The new controller keeps the waypoint path's speed caps (as the identified gain
        // scales them).
        if !self.speed_caps.is_empty() {
            let scale = self.speed_scale();
            self.steering
                .set_speed_caps(self.speed_caps.iter().map(|c| c * scale).collect());
        }
        self.tracking.estimator = crate::vision::KalmanEstimator::for_rig(
            &self.config.estimator,
            &self.config.particle,
            &self.config.water,
            &self.config.coils,
        );
        // The identified force gain is applied to it at the next tick.
        self.timing_source = "identified";
    }

    /// The telemetry's `timing_identification` (`None` before the first run).
    pub(super) fn timing_info(&self) -> Option<TimingIdentificationInfo> {
        if let Some(run) = &self.timing_run {
            return Some(TimingIdentificationInfo {
                state: "running",
                progress: run.next as f64 / run.pattern.len().max(1) as f64,
                ..TimingIdentificationInfo::default()
            });
        }
        Some(match self.timing_outcome.as_ref()? {
            TimingOutcome::Done(fit) => TimingIdentificationInfo {
                state: "done",
                progress: 1.0,
                delay_s: Some(fit.delay_s),
                delay_interval_s: Some(fit.delay_interval_s),
                exposure_s: Some(fit.exposure_s),
                exposure_interval_s: Some(fit.exposure_interval_s),
                exposure_refused: fit.exposure_refused.clone(),
                gain: Some(fit.gain),
                rms_residual_um: Some(fit.rms_residual_um),
                rms_residual_told_um: fit.rms_residual_told_um,
                frames: fit.frames,
                left_out: fit.left_out,
                message: None,
            },
            TimingOutcome::Failed(m) => TimingIdentificationInfo {
                state: "failed",
                message: Some(m.clone()),
                ..TimingIdentificationInfo::default()
            },
        })
    }

    /// The last run's fit, for the caller to save.
    pub fn timing_fit(&self) -> Option<&TimingFit> {
        match self.timing_outcome.as_ref()? {
            TimingOutcome::Done(fit) => Some(fit),
            TimingOutcome::Failed(_) => None,
        }
    }

    /// A timing identification is under way.
    pub fn timing_running(&self) -> bool {
        self.timing_run.is_some()
    }
}
