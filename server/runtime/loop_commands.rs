//! The loop's commands: what handlers may change between ticks, each checked before anything
//! changes (a refused command changes nothing) and answered with the resource's new revision.
//! A client's request is applied by [`super::loop_requests`].

use nalgebra::Vector2;

use super::commands::{Command, CommandError};
use super::loop_core::{camera_bounds, LoopCore};
use super::safety::FaultKind;
use super::telemetry::{Event, Resource};
use super::timing::TickClock;
use crate::config::ControlConfig;
use crate::control::{Goal, Mode, Path};
use crate::planning::{CombinedPlanner, Obstacle, PlannerMode};

impl LoopCore {
    /// Apply a command and send its reply. `Shutdown` is the caller's business.
    pub fn handle(&mut self, command: Command, clock: &dyn TickClock) {
        match command {
            Command::Request { request, reply } => {
                let _ = reply.send(self.request(request, clock));
            }
            Command::EmergencyStop { reason, reply } => {
                self.cancel_timing("the emergency stop");
                self.emergency_stop(&reason);
                let _ = reply.send(Ok(()));
            }
            Command::SpeedMap { map } => self.set_speed_map(map),
            Command::OperatorLost { who } => {
                self.cancel_timing("the operator was lost");
                if self.mode.drives() {
                    self.latch(
                        FaultKind::OperatorLost,
                        format!("no heartbeat from the operator holding the lease ({who})"),
                    );
                }
            }
            Command::LeaseReleased { who, reply } => {
                let driving = self.mode.drives() || self.timing_running();
                self.cancel_timing("the lease was released");
                if driving {
                    tracing::warn!(%who, "lease released while driving: mode idle, coils off");
                    self.change_mode(Mode::Idle);
                    if let Err(e) = self.coils_off() {
                        self.latch(FaultKind::CoilDriverFailed, e.to_string());
                    }
                }
                let _ = reply.send(Ok(driving));
            }
            Command::PendingCalibration { reply } => {
                let _ = reply.send(self.pending_calibration());
            }
            Command::ApplyCalibration {
                calibration,
                saved_to,
                reply,
            } => {
                self.cancel_timing("a calibration");
                let _ = reply.send(self.apply_calibration(calibration, saved_to));
            }
            Command::SimFaults { faults, reply } => {
                self.cancel_timing("injected twin faults");
                let _ = reply.send(self.set_sim_faults(faults));
            }
            Command::Shutdown => {}
        }
    }

    /// A point of a command must be finite and inside the reservoir (the one check,
    /// `geometry::check_in_reservoir`).
    fn check_point(&self, field: &str, p: Vector2<f64>) -> Result<(), CommandError> {
        crate::geometry::check_in_reservoir(field, p.x, p.y, self.config.rig.reservoir_width_um)
            .map_err(|e| CommandError::invalid(field, e.to_string()))
    }

    pub fn set_target(&mut self, target_um: Option<Vector2<f64>>) -> Result<u64, CommandError> {
        if let Some(t) = target_um {
            self.check_point("target", t)?;
        }
        self.scene.target_um = target_um;
        match (self.mode, target_um) {
            (Mode::Hold, Some(t)) => self.steering.set_goal(Goal::Hold { target_um: t }),
            (Mode::Potential | Mode::Combined, Some(t)) => {
                self.steering
                    .set_planner_goal(t)
                    .map_err(|e| CommandError::invalid("target", e.to_string()))?;
            }
            (Mode::Hold | Mode::Potential | Mode::Combined, None) => self.change_mode(Mode::Idle),
            _ => {}
        }
        Ok(self.bump(Resource::Target))
    }

    pub fn set_waypoints(
        &mut self,
        waypoints_um: Vec<Vector2<f64>>,
        closed: bool,
    ) -> Result<u64, CommandError> {
        for (k, p) in waypoints_um.iter().enumerate() {
            self.check_point(&format!("waypoints[{k}]"), *p)?;
        }
        self.scene.waypoints = Path::new(waypoints_um, closed);
        if self.mode == Mode::Follow {
            if self.scene.waypoints.waypoints_um.is_empty() {
                self.change_mode(Mode::Idle);
            } else {
                self.follow_waypoints();
            }
        }
        Ok(self.bump(Resource::Waypoints))
    }

    pub fn set_obstacles(&mut self, obstacles: Vec<Obstacle>) -> Result<u64, CommandError> {
        crate::planning::validate_obstacles(&obstacles, &self.path_planner.limits()).map_err(
            |e| CommandError::invalid(e.field().unwrap_or("obstacles".into()), e.to_string()),
        )?;
        self.scene.obstacles = obstacles;
        Ok(self.bump(Resource::Obstacles))
    }

    pub fn set_control(&mut self, control: ControlConfig) -> Result<u64, CommandError> {
        control
            .validate()
            .map_err(|e| CommandError::invalid(e.key, e.message))?;
        let kind_changed = control.controller != self.config.control.controller;
        let (old, new) = (&self.config.control.follower, &control.follower);
        let speeds_changed =
            (old.cruise_um_s, old.speed_margin) != (new.cruise_um_s, new.speed_margin);
        if control.allocator != self.config.control.allocator {
            self.steering.replace_allocator(control.allocator.build());
        }
        self.steering.replace_controller(control.build_controller());
        if kind_changed {
            tracing::info!(controller = ?control.controller, "controller changed");
        }
        self.config.control = control;
        if speeds_changed {
            // The planner's move table (a few ms on the loop thread): only when it changes.
            self.refresh_time_model();
        }
        // The new controller (and margin) gets the schedule again.
        if self.mode == Mode::Follow {
            self.schedule_speeds();
        }
        Ok(self.bump(Resource::Controller))
    }

    /// Follow the waypoints, with the speed schedule when there is one.
    fn follow_waypoints(&mut self) {
        self.steering.set_goal(Goal::Follow {
            path: self.scene.waypoints.clone(),
        });
        self.schedule_speeds();
    }

    /// The force-authority map arrives (computed off the loop): the speed schedule
    /// (`loop.speed_schedule`) and the planner's time objective use it from now on.
    pub fn set_speed_map(&mut self, map: std::sync::Arc<crate::authority::AuthorityMap>) {
        if self
            .speed_map
            .as_ref()
            .is_some_and(|m| std::sync::Arc::ptr_eq(m, &map))
        {
            return;
        }
        self.speed_map = Some(map);
        self.refresh_time_model();
        if self.mode == Mode::Follow {
            self.schedule_speeds();
        }
    }

    /// The path planner's time model: the map, with the follower's cruise speed and margin.
    pub(super) fn refresh_time_model(&mut self) {
        let follower = &self.config.control.follower;
        let model = self.speed_map.as_ref().map(|m| crate::planning::TimeModel {
            field: m.clone(),
            cruise_um_s: follower.cruise_um_s,
            // The identified gain scales every reachable speed (issue 26).
            margin: follower.speed_margin * self.speed_scale(),
        });
        self.path_planner.set_time_model(model);
    }

    /// The cruise caps of the waypoint path (the controller follows it), from the
    /// force-authority map (`authority::speed_schedule`: the follower's speed margin times the
    /// slowest speed along each segment, sampled every `SAMPLE_STEP_UM`); none without a map or
    /// with `loop.speed_schedule` off.
    fn schedule_speeds(&mut self) {
        self.speed_caps.clear();
        let Some(map) = &self.speed_map else {
            return;
        };
        if !self.config.control_loop.speed_schedule {
            return;
        }
        let margin = self.config.control.follower.speed_margin;
        self.speed_caps = crate::authority::speed_schedule(
            map,
            &self.scene.waypoints,
            margin,
            crate::planning::time_objective::SAMPLE_STEP_UM,
        );
        let scale = self.speed_scale();
        self.steering
            .set_speed_caps(self.speed_caps.iter().map(|c| c * scale).collect());
    }

    /// Driving needs no latched fault and no calibration in progress.
    pub(super) fn may_drive(&self) -> Result<(), CommandError> {
        if let Some(f) = self.faults.first() {
            return Err(CommandError::conflict(format!(
                "a fault is latched ({:?}: {}): reset it first",
                f.kind, f.message
            )));
        }
        if self.calibration.active {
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
                    .scene
                    .target_um
                    .ok_or_else(|| CommandError::conflict("no target set: PUT target first"))?;
                self.steering.set_goal(Goal::Hold { target_um: t });
            }
            Mode::Follow => {
                if self.scene.waypoints.waypoints_um.is_empty() {
                    return Err(CommandError::conflict(
                        "no waypoints: add waypoints or plan a path first",
                    ));
                }
                self.follow_waypoints();
            }
            Mode::Potential | Mode::Combined => {
                let t = self
                    .scene
                    .target_um
                    .ok_or_else(|| CommandError::conflict("no target set: PUT target first"))?;
                let mut config = self.config.clone();
                config.planning.mode = if mode == Mode::Potential {
                    PlannerMode::Potential
                } else {
                    PlannerMode::Combined
                };
                let bounds = camera_bounds(&self.config, &self.calibration.transform);
                let mut planner = CombinedPlanner::new(&config.planning, &config.rig, bounds)
                    .map_err(|e| CommandError::conflict(e.to_string()))?;
                planner
                    .set_goal(t)
                    .map_err(|e| CommandError::invalid("target", e.to_string()))?;
                self.steering.replace_planner(planner);
            }
            Mode::Jog => self.arm_jog(),
        }
        self.steering.reset_allocator();
        self.change_mode(mode);
        Ok(self.revisions.mode)
    }

    /// Go with what is set: follow the waypoints if there are any, else hold the target. Decided
    /// here, on the loop's own scene, so a page that has not yet seen its last edit come back in
    /// telemetry still goes where it just said (a Go right after a preset follows the preset).
    pub fn go(&mut self) -> Result<u64, CommandError> {
        if !self.scene.waypoints.waypoints_um.is_empty() {
            self.set_mode(Mode::Follow)
        } else if self.scene.target_um.is_some() {
            self.set_mode(Mode::Hold)
        } else {
            Err(CommandError::conflict(
                "nothing to go to: set a target or add waypoints first",
            ))
        }
    }

    /// Stop moving: hold the bead at its current estimate. The target, the waypoints and the
    /// obstacles stay, so Go resumes; the hold point is the telemetry's `setpoint_um`.
    pub fn hold_here(&mut self) -> Result<u64, CommandError> {
        self.may_drive()?;
        let here = self.position_um().ok_or_else(|| {
            CommandError::conflict("the bead is not tracked: select a particle first")
        })?;
        self.steering.set_goal(Goal::Hold { target_um: here });
        self.steering.reset_allocator();
        self.change_mode(Mode::Hold);
        Ok(self.revisions.mode)
    }

    pub fn select_particle(&mut self, id: u32) -> Result<u64, CommandError> {
        let particle = self
            .tracking
            .particles
            .iter()
            .find(|p| p.id == id)
            .copied()
            .ok_or_else(|| CommandError::NotFound {
                message: format!("no particle with id {id} in the last frame"),
            })?;
        self.tracking.tracker.start_at(particle.x_px, particle.y_px);
        Ok(self.tracking_restarted())
    }

    /// A newly chosen bead: forget the estimate and loss of the last one.
    fn tracking_restarted(&mut self) -> u64 {
        self.tracking.estimator.reset();
        self.reset_identification();
        self.tracking.last_detection = None;
        self.tracking.lost_since_s = None;
        self.steering.reset_allocator();
        self.bump(Resource::Particles)
    }

    /// Steer the bead nearest `at_um` in the last frame (as clicking it would), starting the
    /// tracker on it.
    pub fn select_bead_near(&mut self, at_um: Vector2<f64>) -> Result<u64, CommandError> {
        let frame = self
            .tracking
            .last_frame
            .clone()
            .ok_or_else(|| CommandError::NotFound {
                message: "no camera frame yet to find a bead in".into(),
            })?;
        let near_px = self.calibration.transform.rig_to_px(at_um);
        self.tracking
            .tracker
            .acquire(&frame, Some(near_px))
            .map_err(|e| CommandError::NotFound {
                message: format!("no bead near ({:.0}, {:.0}) um: {e}", at_um.x, at_um.y),
            })?;
        Ok(self.tracking_restarted())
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
            self.events.push(Event::FaultsCleared {
                time_s: self.timer.time_s,
            });
            tracing::info!("faults reset");
        }
        self.gate.reset();
        self.change_mode(Mode::Idle);
        self.steering.reset_allocator();
    }
}
