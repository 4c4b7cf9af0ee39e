//! A run's summary metrics, as the experiment suite computes them
//! ([`crate::experiments::metrics`]): mean speed over ground, RMS and largest distance from the
//! path, tracking error and lost ticks; the fraction of ticks the estimator's model did not
//! fit (`model_mismatch_fraction`) and what was not calibrated (`uncalibrated`: `camera`,
//! `timing`, `field`). Pure.

use nalgebra::Vector2;
use serde_json::{json, Value};

use super::tick_record::TickRecord;
use crate::control::Path;
use crate::experiments::metrics::{rms_distance_um, trajectory_speed_um_s, Sample};
use crate::runtime::Telemetry;

#[derive(Default)]
pub struct RunMetrics {
    samples: Vec<Sample>,
    /// The path being followed (the last scene's waypoints) [um].
    path: Option<Path>,
    lost_ticks: u64,
    /// Squared estimate-minus-truth distance summed, and its count (simulated) [um^2].
    estimate_error_sq_um2: f64,
    estimate_error_n: u64,
    /// Ticks seen, and those with `model_mismatch` raised.
    ticks: u64,
    mismatch_ticks: u64,
    /// What was not calibrated at any tick of the run (`calibration_status.uncalibrated`).
    uncalibrated: std::collections::BTreeSet<&'static str>,
}

fn or_nan(v: Option<f64>) -> f64 {
    v.unwrap_or(f64::NAN)
}

impl RunMetrics {
    pub fn set_path(&mut self, t: &Telemetry) {
        self.path = (t.waypoints_um.len() >= 2).then(|| {
            Path::new(
                t.waypoints_um
                    .iter()
                    .map(|p| Vector2::new(p[0], p[1]))
                    .collect(),
                t.waypoints_closed,
            )
        });
    }

    /// What the run's telemetry says of its calibration: a figure of the run is only as
    /// calibrated as its least calibrated tick.
    pub fn note_calibration(&mut self, t: &Telemetry) {
        self.uncalibrated
            .extend(t.calibration_status.uncalibrated.iter().copied());
    }

    pub fn push(&mut self, r: &TickRecord) {
        self.ticks += 1;
        self.mismatch_ticks += r.model_mismatch as u64;
        let (Some(x), Some(y)) = (r.estimate_x_um, r.estimate_y_um) else {
            self.lost_ticks += 1;
            return;
        };
        let (tx, ty) = (r.truth_x_um.unwrap_or(x), r.truth_y_um.unwrap_or(y));
        if let (Some(a), Some(b)) = (r.truth_x_um, r.truth_y_um) {
            self.estimate_error_sq_um2 += (a - x).powi(2) + (b - y).powi(2);
            self.estimate_error_n += 1;
        }
        self.lost_ticks += (r.tracking == "lost") as u64;
        self.samples.push(Sample {
            t_s: r.time_s,
            x_um: x,
            y_um: y,
            true_x_um: tx,
            true_y_um: ty,
            setpoint_x_um: or_nan(r.setpoint_x_um),
            setpoint_y_um: or_nan(r.setpoint_y_um),
            cross_track_um: or_nan(r.cross_track_um),
            segment: r.segment.map_or(-1, |s| s as i64),
            request_fx_n: r.force_request_x_n,
            request_fy_n: r.force_request_y_n,
            force_x_n: r.force_x_n,
            force_y_n: r.force_y_n,
            i_px_a: r.current_px_a,
            i_mx_a: r.current_mx_a,
            i_py_a: r.current_py_a,
            i_my_a: r.current_my_a,
            lost: r.tracking == "lost",
            // Not measured here: the model's still water.
            water_x_um_s: 0.0,
            water_y_um_s: 0.0,
            drag_ratio: 1.0,
        });
    }

    /// The metrics as one JSON object (numbers; NaN left out).
    pub fn summary(&self) -> Value {
        let s = &self.samples;
        let mut m = serde_json::Map::new();
        let mut put = |k: &str, v: f64| {
            if v.is_finite() {
                m.insert(k.into(), json!(v));
            }
        };
        if let (Some(first), Some(last)) = (s.first(), s.last()) {
            let (t0, t1) = (first.t_s, last.t_s);
            put("duration_s", t1 - t0);
            put("mean_speed_um_s", trajectory_speed_um_s(s, t0, t1));
            if let Some(path) = &self.path {
                put(
                    "rms_path_distance_um",
                    rms_distance_um(s, &|p| path.distance_um(p), t0, t1),
                );
                put(
                    "max_path_distance_um",
                    s.iter()
                        .map(|x| path.distance_um(x.truth()))
                        .fold(0.0, f64::max),
                );
            }
            let ct: Vec<f64> = s
                .iter()
                .map(|x| x.cross_track_um)
                .filter(|v| v.is_finite())
                .collect();
            if !ct.is_empty() {
                put(
                    "rms_cross_track_um",
                    (ct.iter().map(|v| v * v).sum::<f64>() / ct.len() as f64).sqrt(),
                );
            }
        }
        if self.estimate_error_n > 0 {
            put(
                "rms_estimate_error_um",
                (self.estimate_error_sq_um2 / self.estimate_error_n as f64).sqrt(),
            );
        }
        put("lost_ticks", self.lost_ticks as f64);
        if self.ticks > 0 {
            put(
                "model_mismatch_fraction",
                self.mismatch_ticks as f64 / self.ticks as f64,
            );
        }
        // Not a number: what the figures above are not calibrated for.
        m.insert("uncalibrated".into(), json!(self.uncalibrated));
        Value::Object(m)
    }
}
