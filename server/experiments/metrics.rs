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

/// The nearest point of `path` to `p`: its arc length from the first waypoint [um] and the
/// unit tangent of its segment.
pub fn nearest_on(path: &Path, p: Vector2<f64>) -> Option<(f64, Vector2<f64>)> {
    nearest(feet(path, p, None))
}

/// A point on the path: (distance from the bead [um], arc [um], unit tangent).
type Foot = (f64, f64, Vector2<f64>);

fn nearest(feet: Vec<Foot>) -> Option<(f64, Vector2<f64>)> {
    feet.into_iter()
        .min_by(|a, b| a.0.total_cmp(&b.0))
        .map(|(_, arc, tangent)| (arc, tangent))
}

/// Each segment's nearest point to `p`; with `window` = (arc, reach) [um], only among the
/// segment's points within reach of that arc along the path (wrapping on a closed path), and
/// segments with none are left out.
fn feet(path: &Path, p: Vector2<f64>, window: Option<(f64, f64)>) -> Vec<Foot> {
    let total = path.length_um();
    let mut at = 0.0;
    let mut out = Vec::new();
    for k in 0..path.segment_count() {
        let Some(f) = path.frame(k, p) else { continue };
        let point = |x: f64| f.from + f.tangent * (x * f.length_um);
        let mut s = Some(f.progress.clamp(0.0, 1.0));
        if let Some((around, reach)) = window {
            let gap = |arc: f64| {
                let d = arc - around;
                if path.closed && total > 0.0 {
                    (d - total * (d / total).round()).abs()
                } else {
                    d.abs()
                }
            };
            let steps = 32;
            s = (0..=steps)
                .map(|i| i as f64 / steps as f64)
                .chain(s)
                .filter(|&x| gap(at + x * f.length_um) <= reach)
                .min_by(|a, b| (point(*a) - p).norm().total_cmp(&(point(*b) - p).norm()));
        }
        if let Some(s) = s {
            out.push(((point(s) - p).norm(), at + s * f.length_um, f.tangent));
        }
        at += f.length_um;
    }
    out
}

/// Reach along the path within which the next sample's nearest point is looked for [um]: far
/// more than a bead moves in a tick, far less than the figure-eight's branches are apart.
const FOLLOW_REACH_UM: f64 = 150.0;

/// Each sample's nearest point on `path` (arc [um], tangent), followed from sample to sample:
/// after the first, only points within [`FOLLOW_REACH_UM`] along the path of the last one
/// count, so where a path crosses itself (the figure-eight) the bead stays on its branch.
/// The first point can sit where the path crosses itself (the figure-eight starts there): of
/// the places within 5 um of the nearest, the one whose direction the bead then moves along.
pub fn arcs_along(path: &Path, points: &[Vector2<f64>]) -> Vec<Option<(f64, Vector2<f64>)>> {
    let mut last: Option<f64> = None;
    let heading = points.first().and_then(|&p0| {
        points
            .iter()
            .find(|p| (*p - p0).norm() > 20.0)
            .map(|p| (p - p0).normalize())
    });
    let start = |p: Vector2<f64>| {
        let Some(heading) = heading else {
            return nearest_on(path, p);
        };
        let feet = feet(path, p, None);
        let d_best = feet.iter().map(|f| f.0).fold(f64::INFINITY, f64::min);
        feet.into_iter()
            .filter(|f| f.0 <= d_best + 5.0)
            .max_by(|a, b| a.2.dot(&heading).total_cmp(&b.2.dot(&heading)))
            .map(|(_, arc, tangent)| (arc, tangent))
    };
    points
        .iter()
        .map(|&p| {
            let found = match last {
                Some(arc) => nearest(feet(path, p, Some((arc, FOLLOW_REACH_UM))))
                    .or_else(|| nearest_on(path, p)),
                None => start(p),
            };
            if let Some((arc, _)) = found {
                last = Some(arc);
            }
            found
        })
        .collect()
}

/// The samples from `from_s` to `to_s` (both included).
fn in_window(samples: &[Sample], from_s: f64, to_s: f64) -> Vec<&Sample> {
    samples
        .iter()
        .filter(|s| s.t_s >= from_s && s.t_s <= to_s)
        .collect()
}

/// Mean speed along the commanded path between `from_s` and `to_s`: the arc length the bead's
/// nearest point on the path advanced, over the time [um/s] (thesis: "average velocity"; path
/// length over time). Brownian jitter across the path adds nothing, unlike the length of the
/// trajectory; on a closed path the arc wraps, so laps add up.
pub fn mean_speed_um_s(samples: &[Sample], path: &Path, from_s: f64, to_s: f64) -> f64 {
    let window = in_window(samples, from_s, to_s);
    if window.len() < 2 {
        return f64::NAN;
    }
    let total = path.length_um();
    let points: Vec<Vector2<f64>> = window.iter().map(|s| s.truth()).collect();
    let mut arcs = arcs_along(path, &points).into_iter().flatten();
    let Some((mut last, _)) = arcs.next() else {
        return f64::NAN;
    };
    let mut progress = 0.0;
    for (arc, _) in arcs {
        let mut d = arc - last;
        if path.closed && total > 0.0 {
            // The shorter way round: a wrap past the first waypoint is progress, not a lap back.
            d -= total * (d / total).round();
        }
        progress += d;
        last = arc;
    }
    progress / (window[window.len() - 1].t_s - window[0].t_s)
}

/// Mean speed over ground between `from_s` and `to_s`: the length of the true trajectory over
/// the time [um/s]. For a recorded run, whatever it did (a path, a hold, a potential-field run);
/// the suite's path runs use [`mean_speed_um_s`], which Brownian jitter does not inflate.
pub fn trajectory_speed_um_s(samples: &[Sample], from_s: f64, to_s: f64) -> f64 {
    let window = in_window(samples, from_s, to_s);
    if window.len() < 2 {
        return f64::NAN;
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
    /// Mean speed of the approach: the distance from start to target over the time until the
    /// bead first comes within `band_um` of the target [um/s]; NaN if it never does.
    pub speed_um_s: f64,
    /// Time after which the error stays within `band_um` of the target [s]; NaN when the bead
    /// is outside the band at the end of the run (it never settled).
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
        }
    }
    m.speed_um_s = samples
        .iter()
        .find(|s| (s.truth() - target).norm() <= band_um)
        .map_or(f64::NAN, |s| (target - start).norm() / s.t_s.max(1e-9));
    let out = |s: &&Sample| (s.truth() - target).norm() > band_um;
    m.settling_time_s = match samples.last() {
        None => f64::NAN,
        Some(last) if out(&last) => f64::NAN,
        Some(_) => samples.iter().rev().find(out).map_or(0.0, |s| s.t_s),
    };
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::path::presets;

    fn at(t_s: f64, p: Vector2<f64>) -> Sample {
        Sample {
            t_s,
            x_um: p.x,
            y_um: p.y,
            true_x_um: p.x,
            true_y_um: p.y,
            setpoint_x_um: f64::NAN,
            setpoint_y_um: f64::NAN,
            cross_track_um: f64::NAN,
            segment: -1,
            request_fx_n: 0.0,
            request_fy_n: 0.0,
            force_x_n: 0.0,
            force_y_n: 0.0,
            i_px_a: 0.0,
            i_mx_a: 0.0,
            i_py_a: 0.0,
            i_my_a: 0.0,
            lost: false,
        }
    }

    #[test]
    fn mean_speed_is_progress_along_the_path_over_time_laps_included() {
        // 1.5 laps of a 400 um square in 6 s, with +-5 um jitter across the path.
        let square = presets::square(Vector2::zeros(), 100.0);
        let samples: Vec<Sample> = (0..=600)
            .map(|k| {
                let arc = k as f64; // 1 um per sample, 100 samples per s
                let (a, b) = square.segment((arc / 100.0) as usize).unwrap();
                let along = (b - a).normalize();
                let jitter = if k % 2 == 0 { 5.0 } else { -5.0 };
                let p = a + along * (arc % 100.0) + Vector2::new(-along.y, along.x) * jitter;
                at(k as f64 / 100.0, p)
            })
            .collect();
        let v = mean_speed_um_s(&samples, &square, 0.0, 6.0);
        assert!((v - 100.0).abs() < 1.0, "{v}");
    }

    /// Found on the harder twin: on the figure-eight the nearest point jumped to the other
    /// branch where the curve crosses itself, and a run's mean speed came out negative.
    #[test]
    fn mean_speed_follows_the_branch_where_a_path_crosses_itself() {
        let eight = presets::figure_eight(Vector2::zeros(), 1600.0, 1000.0, 48);
        let total = eight.length_um();
        // Once round at constant speed, sampled along the waypoints' polygon 1 um off it.
        let n = 2000;
        let samples: Vec<Sample> = (0..n)
            .map(|k| {
                let mut arc = total * k as f64 / n as f64;
                let mut seg = 0;
                while let Some((a, b)) = eight.segment(seg) {
                    let l = (b - a).norm();
                    if arc <= l {
                        let along = (b - a) / l;
                        let p = a + along * arc + Vector2::new(-along.y, along.x);
                        return at(k as f64 * 0.01, p);
                    }
                    arc -= l;
                    seg += 1;
                }
                unreachable!()
            })
            .collect();
        let v = mean_speed_um_s(&samples, &eight, 0.0, 100.0);
        // total / n um per 0.01 s sample.
        let expected = total / n as f64 / 0.01;
        assert!((v - expected).abs() < 0.01 * expected, "{v} vs {expected}");
    }

    #[test]
    fn settling_time_is_nan_when_the_bead_ends_outside_the_band() {
        let target = Vector2::new(100.0, 0.0);
        let approach: Vec<Sample> = (0..=100)
            .map(|k| at(k as f64 * 0.1, Vector2::new(k as f64 * 0.95, 0.0)))
            .collect();
        let m = step_metrics(&approach, Vector2::zeros(), target, 3.0, 5.0);
        assert!(m.settling_time_s.is_nan(), "{m:?}");
        // Arrives within 10 um at 9.5 s... and settles there when the band is 10 um.
        let m = step_metrics(&approach, Vector2::zeros(), target, 10.0, 5.0);
        assert!((m.settling_time_s - 9.4).abs() < 1e-9, "{m:?}");
        assert!((m.speed_um_s - 100.0 / 9.5).abs() < 1e-9, "{m:?}");
    }
}
