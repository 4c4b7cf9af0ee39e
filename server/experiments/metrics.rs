//! What the thesis measured, computed from a run's samples. Pure.

use nalgebra::Vector2;
use serde::Serialize;

use crate::control::Path;

/// One control tick of a run.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Sample {
    pub t_s: f64,
    /// Measured (tracker or truth) position [um].
    pub x_um: f64,
    pub y_um: f64,
    /// True position (simulated) [um].
    pub true_x_um: f64,
    pub true_y_um: f64,
    /// Setpoint the controller steered to [um] (NaN when none).
    pub setpoint_x_um: f64,
    pub setpoint_y_um: f64,
    /// Signed cross-track error reported by the controller [um] (NaN when none).
    pub cross_track_um: f64,
    /// Segment index (-1 when none).
    pub segment: i64,
    /// Requested and achieved force [N].
    pub request_fx_n: f64,
    pub request_fy_n: f64,
    pub force_x_n: f64,
    pub force_y_n: f64,
    /// Currents applied [A], +x, -x, +y, -y.
    pub i_px_a: f64,
    pub i_mx_a: f64,
    pub i_py_a: f64,
    pub i_my_a: f64,
    /// The tracker lost the bead this tick.
    pub lost: bool,
}

impl Sample {
    pub fn truth(&self) -> Vector2<f64> {
        Vector2::new(self.true_x_um, self.true_y_um)
    }
}

/// Mean speed over ground between `from_s` and `to_s`: length of the true trajectory over the
/// time [um/s] (thesis: "average velocity").
pub fn mean_speed_um_s(samples: &[Sample], from_s: f64, to_s: f64) -> f64 {
    let window: Vec<&Sample> = samples
        .iter()
        .filter(|s| s.t_s >= from_s && s.t_s <= to_s)
        .collect();
    if window.len() < 2 {
        return 0.0;
    }
    let length: f64 = window
        .windows(2)
        .map(|w| (w[1].truth() - w[0].truth()).norm())
        .sum();
    length / (window[window.len() - 1].t_s - window[0].t_s)
}

/// RMS distance of the true trajectory from `reference` over the window [um].
pub fn rms_distance_um(
    samples: &[Sample],
    reference: &dyn Fn(Vector2<f64>) -> f64,
    from_s: f64,
    to_s: f64,
) -> f64 {
    let d: Vec<f64> = samples
        .iter()
        .filter(|s| s.t_s >= from_s && s.t_s <= to_s)
        .map(|s| reference(s.truth()))
        .collect();
    if d.is_empty() {
        return f64::NAN;
    }
    (d.iter().map(|x| x * x).sum::<f64>() / d.len() as f64).sqrt()
}

/// Largest distance of the true trajectory outside a convex polygon (the square's corner
/// overshoot) over the window [um].
pub fn max_outside_um(samples: &[Sample], polygon: &Path, from_s: f64, to_s: f64) -> f64 {
    samples
        .iter()
        .filter(|s| s.t_s >= from_s && s.t_s <= to_s)
        .map(|s| {
            let p = s.truth();
            if inside_convex(&polygon.waypoints_um, p) {
                0.0
            } else {
                polygon.distance_um(p)
            }
        })
        .fold(0.0, f64::max)
}

fn inside_convex(vertices: &[Vector2<f64>], p: Vector2<f64>) -> bool {
    let n = vertices.len();
    if n < 3 {
        return false;
    }
    let mut sign = 0.0;
    for k in 0..n {
        let (a, b) = (vertices[k], vertices[(k + 1) % n]);
        let cross = (b - a).perp(&(p - a));
        if cross != 0.0 {
            if sign == 0.0 {
                sign = cross.signum();
            } else if cross.signum() != sign {
                return false;
            }
        }
    }
    true
}

/// Step response per axis (thesis Part I Fig. 9, Table I).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct StepMetrics {
    /// Speed during the approach per axis: largest speed over 0.5 s [um/s].
    pub speed_x_um_s: f64,
    pub speed_y_um_s: f64,
    pub speed_um_s: f64,
    /// Time after which the error stays within `band_um` of the target [s].
    pub settling_time_s: f64,
    /// Steady state (after settling, or after `steady_from_s`): standard deviation and
    /// largest absolute error per axis [um].
    pub std_error_x_um: f64,
    pub std_error_y_um: f64,
    pub max_error_x_um: f64,
    pub max_error_y_um: f64,
    /// Largest error past the target along the approach [um].
    pub max_overshoot_um: f64,
}

pub fn step_metrics(
    samples: &[Sample],
    start: Vector2<f64>,
    target: Vector2<f64>,
    band_um: f64,
    steady_from_s: f64,
) -> StepMetrics {
    let mut m = StepMetrics::default();
    // Speed: the largest displacement over any 0.5 s window.
    let window_s = 0.5;
    for (i, a) in samples.iter().enumerate() {
        if let Some(b) = samples[i..].iter().find(|b| b.t_s - a.t_s >= window_s) {
            let d = (b.truth() - a.truth()) / (b.t_s - a.t_s);
            m.speed_x_um_s = m.speed_x_um_s.max(d.x.abs());
            m.speed_y_um_s = m.speed_y_um_s.max(d.y.abs());
            m.speed_um_s = m.speed_um_s.max(d.norm());
        }
    }
    let last_out = samples
        .iter()
        .rev()
        .find(|s| (s.truth() - target).norm() > band_um)
        .map(|s| s.t_s)
        .unwrap_or(0.0);
    m.settling_time_s = last_out;
    let approach = (target - start).normalize();
    m.max_overshoot_um = samples
        .iter()
        .map(|s| (s.truth() - target).dot(&approach))
        .fold(0.0, f64::max);
    let steady: Vec<Vector2<f64>> = samples
        .iter()
        .filter(|s| s.t_s >= steady_from_s)
        .map(|s| s.truth() - target)
        .collect();
    if !steady.is_empty() {
        let n = steady.len() as f64;
        let mean = steady.iter().sum::<Vector2<f64>>() / n;
        let var = steady
            .iter()
            .map(|e| (e - mean).component_mul(&(e - mean)))
            .sum::<Vector2<f64>>()
            / n;
        m.std_error_x_um = var.x.sqrt();
        m.std_error_y_um = var.y.sqrt();
        m.max_error_x_um = steady.iter().map(|e| e.x.abs()).fold(0.0, f64::max);
        m.max_error_y_um = steady.iter().map(|e| e.y.abs()).fold(0.0, f64::max);
    }
    m
}
