//! The telemetry projection: the loop's state as the clients see it, once per tick.

use super::loop_core::{pair, LoopCore};
use super::telemetry::{
    CalibrationInfo, EstimateInfo, FrameInfo, ObstacleInfo, PlannerInfo, Telemetry, TrackState,
    TrackingInfo,
};
use crate::vision::marker_calibration::TransformSource;

impl LoopCore {
    pub fn telemetry(&self) -> Telemetry {
        let estimate = self.tracking.estimator.estimate().map(|e| EstimateInfo {
            x_um: e.position_um.x,
            y_um: e.position_um.y,
            vx_um_s: e.velocity_um_s.x,
            vy_um_s: e.velocity_um_s.y,
            sigma_um: e.position_cov_um2.diagonal().max().max(0.0).sqrt(),
            drift_x_um_s: e.unexplained_velocity_um_s.x,
            drift_y_um_s: e.unexplained_velocity_um_s.y,
        });
        let state = if self.calibration.active {
            TrackState::Calibrating
        } else if self.tracking.lost_since_s.is_some() {
            TrackState::Lost
        } else if self.tracking.last_detection.is_some() {
            TrackState::Tracking
        } else {
            TrackState::Searching
        };
        let d = self.tracking.last_detection;
        let frame = self.tracking.last_frame.as_ref();
        Telemetry {
            tick: self.timer.tick,
            time_s: self.timer.time_s,
            simulated: self.sim.is_some(),
            frame: FrameInfo {
                seq: frame.map_or(0, |f| f.seq),
                timestamp_s: frame.map_or(0.0, |f| f.timestamp_s),
                captured_unix_ms: self.timer.captured_unix_ms,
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
                lost_for_s: self
                    .tracking
                    .lost_since_s
                    .map_or(0.0, |t| self.timer.time_s - t),
                message: self.tracking.lost_message.clone(),
            },
            estimate,
            particles: self.tracking.particles.clone(),
            target_um: self.scene.target_um.map(pair),
            waypoints_um: self
                .scene
                .waypoints
                .waypoints_um
                .iter()
                .map(|p| pair(*p))
                .collect(),
            waypoints_closed: self.scene.waypoints.closed,
            planned_path_um: self
                .scene
                .planned_path_um
                .iter()
                .map(|p| pair(*p))
                .collect(),
            segment: self.last.output.segment,
            finished: self.last.output.finished,
            cross_track_um: self.last.output.cross_track_um,
            speed_cap_um_s: self.speed_cap_now(),
            jog: self.jog_info(),
            setpoint_um: self.last.output.setpoint_um.map(pair),
            obstacles: self
                .scene
                .obstacles
                .iter()
                .map(|o| {
                    let c = o.at(self.timer.time_s);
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
            planner: self.last.plan_step.map(|s| PlannerInfo {
                status: s.status,
                sub_target_um: s.target_um.map(pair),
                local_minimum: s.local_minimum,
                stuck: s.stuck,
                escaping: s.escaping,
                replanned: s.replanned,
            }),
            demand: self.last.output.demand,
            currents_a: self.coils.applied().0,
            max_current_a: self.coils.limit_a(),
            force_request_n: pair(self.last.allocation.requested_n),
            force_n: pair(self.last.allocation.force_n),
            saturated: self.last.allocation.saturated,
            control: self.config.control.clone(),
            identification: self.identification_info(),
            model_mismatch: self.model_mismatch(),
            innovations: self.innovations_info(),
            calibration_status: self.calibration_status(),
            timing_identification: self.timing_info(),
            timing: self.timer.timing,
            revisions: self.revisions,
            calibration: CalibrationInfo {
                transform: self.calibration.transform,
                source: match self.calibration.source {
                    TransformSource::Calibrated(_) => "calibrated",
                    TransformSource::Nominal => "nominal",
                },
                active: self.calibration.active,
                pending: self.calibration.pending,
            },
            truth: self.sim.as_ref().map(|s| s.truth()),
        }
    }
}

impl LoopCore {
    /// The speed schedule's cap on the segment followed now [um/s], while following.
    fn speed_cap_now(&self) -> Option<f64> {
        let k = self.last.output.segment?;
        let n = self.speed_caps.len();
        (self.mode == crate::control::Mode::Follow && n > 0)
            .then(|| self.speed_caps[k % n] * self.speed_scale())
            .filter(|c| c.is_finite())
    }
}
