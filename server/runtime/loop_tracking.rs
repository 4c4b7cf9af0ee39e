//! Tracking in the tick: the steered bead (tracker + estimator, losing and recovering it) and
//! every bead in view (full-frame detection with stable ids).

use super::loop_core::LoopCore;
use super::telemetry::{Event, ParticleInfo};
use crate::frame::Frame;

impl LoopCore {
    pub(super) fn track(&mut self, frame: &Frame, dt: f64) {
        let transform = self.calibration.transform;
        let t = &mut self.tracking;
        // From the last frame to this one with the forces that acted in between.
        let now = frame.timestamp_s;
        let _ = t.forces.predict(&mut t.estimator, now - dt, now);
        let exposure = self.config.estimator.exposure_s;
        // What acted during this frame's exposure is still wanted (and, identifying the
        // force gain, since the previous frame).
        let needed_from = self.forces_needed_from(now, dt);
        let t = &mut self.tracking;
        t.forces.forget_before(needed_from);
        let prediction_px = t
            .estimator
            .estimate()
            .map(|e| transform.rig_to_px(e.position_um));
        let found = match t.tracker.update(frame, prediction_px) {
            Err(crate::vision::TrackLost::NoStart) => t.tracker.acquire(frame, None),
            other => other,
        };
        t.measured = None;
        let lost = match found {
            Ok(detection) => {
                let z = detection.position_um(&transform);
                t.measured = Some((now, z));
                let sigma = detection.sigma_um(&transform).max(1e-3);
                let during = t.forces.pieces(now - exposure, now);
                let result = t.estimator.update_exposed(z, sigma, &during);
                self.watch_innovation(&result, now);
                match result {
                    Ok(_) => {
                        self.identify(&detection, z, sigma, now, dt);
                        let t = &mut self.tracking;
                        if t.lost_since_s.take().is_some() {
                            self.events.push(Event::TrackRecovered {
                                time_s: self.timer.time_s,
                            });
                        }
                        t.lost_message = None;
                        t.last_detection = Some(detection);
                        None
                    }
                    Err(e) => Some(e.to_string()),
                }
            }
            Err(lost) => Some(lost.to_string()),
        };
        if let Some(message) = lost {
            self.identification_gap();
            self.lose(message);
        }
    }

    fn lose(&mut self, message: String) {
        if self.tracking.lost_since_s.is_none() {
            self.tracking.lost_since_s = Some(self.timer.time_s);
            self.events.push(Event::TrackLost {
                time_s: self.timer.time_s,
                message: message.clone(),
            });
        }
        self.tracking.lost_message = Some(message);
    }

    pub(super) fn detect_all(&mut self, frame: &Frame) {
        let transform = self.calibration.transform;
        let t = &mut self.tracking;
        let Ok(tracks) = t.multi.update(frame) else {
            return;
        };
        let steered = t.last_detection.filter(|_| t.lost_since_s.is_none());
        t.particles = tracks
            .iter()
            .filter(|t| t.misses == 0)
            .map(|t| {
                let d = t.detection;
                let p = d.position_um(&transform);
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
}
