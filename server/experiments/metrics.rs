//! What the thesis measured, and what a lab should, computed from a run's samples: the step's
//! settling and steady-state error, a path's speed, accuracy and corners, a planner's arrival.
//! Each task has its own metric struct ([`StepResult`], [`FollowResult`], [`PlanResult`]);
//! every error is given from the true position (the twin's) and, beside it, from the tracker's
//! estimate (what a lab can report). Pure.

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
    /// The water at the steered bead (simulated truth, from the twin; still water where there
    /// is none): its velocity [um/s] and the bead's drag over Stokes's in the model's water.
    /// What the plant allows along a path depends on them (the honest `speed_to_limit`).
    pub water_x_um_s: f64,
    pub water_y_um_s: f64,
    pub drag_ratio: f64,
}

impl Sample {
    pub fn truth(&self) -> Vector2<f64> {
        Vector2::new(self.true_x_um, self.true_y_um)
    }

    /// The tracker's estimate [um] (NaN while there is none).
    pub fn measured(&self) -> Vector2<f64> {
        Vector2::new(self.x_um, self.y_um)
    }

    /// The water at the bead this tick.
    pub fn medium(&self) -> Medium {
        Medium {
            water_um_s: Vector2::new(self.water_x_um_s, self.water_y_um_s),
            drag_ratio: self.drag_ratio,
        }
    }
}

/// The water a bead moves through (simulated truth): what, beside the force, sets how fast it
/// can go.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Medium {
    /// The water's own velocity at the bead [um/s].
    pub water_um_s: Vector2<f64>,
    /// The bead's drag over Stokes's drag in the model's water (1: the model's water).
    pub drag_ratio: f64,
}

impl Medium {
    /// The model's water, still.
    pub const STILL: Medium = Medium {
        water_um_s: Vector2::new(0.0, 0.0),
        drag_ratio: 1.0,
    };

    /// The mean of two (the water over an interval from its ends).
    pub fn mean(a: Medium, b: Medium) -> Medium {
        Medium {
            water_um_s: 0.5 * (a.water_um_s + b.water_um_s),
            drag_ratio: 0.5 * (a.drag_ratio + b.drag_ratio),
        }
    }
}

/// Which position a metric is computed from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Seen {
    /// The bead's true position (the twin's; a lab never has it).
    Truth,
    /// The tracker's estimate through the camera calibration (what a lab can report).
    Tracker,
}

impl Seen {
    fn of(self, s: &Sample) -> Vector2<f64> {
        match self {
            Seen::Truth => s.truth(),
            Seen::Tracker => s.measured(),
        }
    }
}

/// The point of a path a sample is matched to.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PathFoot {
    /// Arc length from the first waypoint [um].
    pub arc_um: f64,
    /// Unit tangent of its segment.
    pub tangent: Vector2<f64>,
    /// The point itself [um].
    pub point_um: Vector2<f64>,
}

/// The nearest point of `path` to `p`: its arc length from the first waypoint [um] and the
/// unit tangent of its segment.
pub fn nearest_on(path: &Path, p: Vector2<f64>) -> Option<PathFoot> {
    nearest(feet(path, p, None))
}

/// A point on the path: (distance from the bead [um], the point).
type Foot = (f64, PathFoot);

fn nearest(feet: Vec<Foot>) -> Option<PathFoot> {
    feet.into_iter()
        .min_by(|a, b| a.0.total_cmp(&b.0))
        .map(|(_, foot)| foot)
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
            let foot = PathFoot {
                arc_um: at + s * f.length_um,
                tangent: f.tangent,
                point_um: point(s),
            };
            out.push(((foot.point_um - p).norm(), foot));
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
pub fn arcs_along(path: &Path, points: &[Vector2<f64>]) -> Vec<Option<PathFoot>> {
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
            .max_by(|a, b| {
                a.1.tangent
                    .dot(&heading)
                    .total_cmp(&b.1.tangent.dot(&heading))
            })
            .map(|(_, foot)| foot)
    };
    points
        .iter()
        .map(|&p| {
            let found = match last {
                Some(arc) => nearest(feet(path, p, Some((arc, FOLLOW_REACH_UM))))
                    .or_else(|| nearest_on(path, p)),
                None => start(p),
            };
            if let Some(foot) = found {
                last = Some(foot.arc_um);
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
    let mut arcs = arcs_along(path, &points)
        .into_iter()
        .flatten()
        .map(|f| f.arc_um);
    let Some(mut last) = arcs.next() else {
        return f64::NAN;
    };
    let mut progress = 0.0;
    for arc in arcs {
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
    rms_distance_seen_um(samples, reference, from_s, to_s, Seen::Truth)
}

/// RMS distance of the trajectory as `seen` from `reference` over the window [um] (samples
/// without a position left out).
pub fn rms_distance_seen_um(
    samples: &[Sample],
    reference: &dyn Fn(Vector2<f64>) -> f64,
    from_s: f64,
    to_s: f64,
    seen: Seen,
) -> f64 {
    let d: Vec<f64> = samples
        .iter()
        .filter(|s| s.t_s >= from_s && s.t_s <= to_s)
        .map(|s| seen.of(s))
        .filter(|p| p.iter().all(|v| v.is_finite()))
        .map(reference)
        .collect();
    if d.is_empty() {
        return f64::NAN;
    }
    (d.iter().map(|x| x * x).sum::<f64>() / d.len() as f64).sqrt()
}

/// Largest distance of the trajectory as `seen` from `reference` over the window [um].
pub fn max_distance_um(
    samples: &[Sample],
    reference: &dyn Fn(Vector2<f64>) -> f64,
    from_s: f64,
    to_s: f64,
    seen: Seen,
) -> f64 {
    samples
        .iter()
        .filter(|s| s.t_s >= from_s && s.t_s <= to_s)
        .map(|s| seen.of(s))
        .filter(|p| p.iter().all(|v| v.is_finite()))
        .map(reference)
        .fold(0.0, f64::max)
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

/// Largest distance of the true trajectory inside a convex polygon from its edges (a corner
/// cut inwards, which [`max_outside_um`] does not see) over the window [um].
pub fn max_inside_um(samples: &[Sample], polygon: &Path, from_s: f64, to_s: f64) -> f64 {
    samples
        .iter()
        .filter(|s| s.t_s >= from_s && s.t_s <= to_s)
        .map(|s| {
            let p = s.truth();
            if inside_convex(&polygon.waypoints_um, p) {
                polygon.distance_um(p)
            } else {
                0.0
            }
        })
        .fold(0.0, f64::max)
}

/// Progress along the commanded path between `from_s` and `to_s`, interval by interval: each
/// sample's true displacement to the next projected on the path's tangent at its foot, the
/// foot, the time step and whether both ends lie within `within_um` of the path. A bead that
/// cuts inside a curve or a corner moves less along the path than its own distance, so unlike
/// the arc its foot sweeps (which [`mean_speed_um_s`] measures, and which runs ahead of the
/// bead inside a curve), this progress can never exceed the distance travelled.
pub fn progress_along(
    samples: &[Sample],
    path: &Path,
    from_s: f64,
    to_s: f64,
    within_um: f64,
) -> Vec<Progress> {
    let window = in_window(samples, from_s, to_s);
    let points: Vec<Vector2<f64>> = window.iter().map(|s| s.truth()).collect();
    let feet = arcs_along(path, &points);
    let close: Vec<bool> = points
        .iter()
        .map(|p| path.distance_um(*p) <= within_um)
        .collect();
    (0..window.len().saturating_sub(1))
        .filter_map(|k| {
            let foot = feet[k]?;
            Some(Progress {
                along_um: (points[k + 1] - points[k]).dot(&foot.tangent),
                dt_s: window[k + 1].t_s - window[k].t_s,
                foot,
                accurate: close[k] && close[k + 1],
                medium: Medium::mean(window[k].medium(), window[k + 1].medium()),
            })
        })
        .collect()
}

/// One interval of [`progress_along`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Progress {
    /// Displacement along the path's tangent [um].
    pub along_um: f64,
    pub dt_s: f64,
    /// Where on the path the interval starts.
    pub foot: PathFoot,
    /// Both ends within the accuracy band of the path.
    pub accurate: bool,
    /// The water over the interval (the mean of its ends).
    pub medium: Medium,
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
    /// Largest distance from the target in the steady state, in the plane [um] (the thesis's
    /// 8.4 um is this, from its per-axis 4.7 and 7.0 um).
    pub max_error_2d_um: f64,
    /// Largest error past the target along the approach [um].
    pub max_overshoot_um: f64,
}

/// [`step_metrics_seen`] from the true positions.
pub fn step_metrics(
    samples: &[Sample],
    start: Vector2<f64>,
    target: Vector2<f64>,
    band_um: f64,
    steady_from_s: f64,
) -> StepMetrics {
    step_metrics_seen(samples, start, target, band_um, steady_from_s, Seen::Truth)
}

/// The step's metrics from the positions as `seen` (samples without one left out).
pub fn step_metrics_seen(
    samples: &[Sample],
    start: Vector2<f64>,
    target: Vector2<f64>,
    band_um: f64,
    steady_from_s: f64,
    seen: Seen,
) -> StepMetrics {
    let known: Vec<(f64, Vector2<f64>)> = samples
        .iter()
        .map(|s| (s.t_s, seen.of(s)))
        .filter(|(_, p)| p.iter().all(|v| v.is_finite()))
        .collect();
    let mut m = StepMetrics::default();
    // Speed: the largest displacement over any 0.5 s window.
    let window_s = 0.5;
    for (i, a) in known.iter().enumerate() {
        if let Some(b) = known[i..].iter().find(|b| b.0 - a.0 >= window_s) {
            let d = (b.1 - a.1) / (b.0 - a.0);
            m.speed_x_um_s = m.speed_x_um_s.max(d.x.abs());
            m.speed_y_um_s = m.speed_y_um_s.max(d.y.abs());
        }
    }
    m.speed_um_s = known
        .iter()
        .find(|s| (s.1 - target).norm() <= band_um)
        .map_or(f64::NAN, |s| (target - start).norm() / s.0.max(1e-9));
    let out = |s: &&(f64, Vector2<f64>)| (s.1 - target).norm() > band_um;
    m.settling_time_s = match known.last() {
        None => f64::NAN,
        Some(last) if out(&last) => f64::NAN,
        Some(_) => known.iter().rev().find(out).map_or(0.0, |s| s.0),
    };
    let approach = (target - start).normalize();
    m.max_overshoot_um = known
        .iter()
        .map(|s| (s.1 - target).dot(&approach))
        .fold(0.0, f64::max);
    let steady: Vec<Vector2<f64>> = known
        .iter()
        .filter(|s| s.0 >= steady_from_s)
        .map(|s| s.1 - target)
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
        m.max_error_2d_um = steady.iter().map(|e| e.norm()).fold(0.0, f64::max);
    }
    m
}

/// A step run's metrics (thesis Part I Fig. 9, Table I).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct StepResult {
    /// From the true positions.
    pub truth: StepMetrics,
    /// From the tracker's estimate (what a lab can report; the thesis's figures are its
    /// tracker's output).
    pub tracker: StepMetrics,
}

/// A path run's metrics (thesis Part I Figs. 10-11, Part II Figs. 9-12).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct FollowResult {
    /// The arc length the bead's nearest point on the path advanced, over the time (the
    /// thesis's "average velocity") [um/s].
    pub mean_speed_um_s: f64,
    /// Progress along the commanded path (displacement along its tangent) over the progress at
    /// the plant's largest speed along the path at the same points: at most about 1, and
    /// cutting inside earns nothing.
    pub speed_to_limit: f64,
    /// Progress along the commanded path counted only while within 5 um of it, over the whole
    /// time [um/s].
    pub accurate_speed_um_s: f64,
    /// Mean largest speed along the path at the feet on it [um/s].
    pub mean_limit_speed_um_s: f64,
    pub rms_cross_track_um: f64,
    pub max_cross_track_um: f64,
    pub rms_shape_error_um: f64,
    pub max_shape_error_um: f64,
    /// The same errors from the tracker's estimate.
    pub tracker_rms_cross_track_um: f64,
    pub tracker_max_cross_track_um: f64,
    pub tracker_rms_shape_error_um: f64,
    /// The square's corners: the largest excursion outside it and inside it [um].
    pub max_overshoot_um: Option<f64>,
    pub max_corner_cut_um: Option<f64>,
    /// Allocation stability: RMS of the largest tick-to-tick current change [A].
    pub current_jump_rms_a: f64,
    /// |F| / (k1 sum I^2), k1 the force per A^2 of one coil alone: 1 for one coil, about 0.7
    /// for the largest-force patterns, near 0 when coils cancel.
    pub mean_force_efficiency: f64,
    /// Share of ticks with an efficiency below 0.2 (opposing coils cancelling).
    pub wasted_current_fraction: f64,
}

/// A planning run's metrics (thesis Part II Figs. 13-16).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct PlanResult {
    /// The true bead came within 30 um of the target.
    pub reached: bool,
    pub time_to_target_s: f64,
    pub final_distance_um: f64,
    /// Smallest distance between the bead's edge and an obstacle's (NaN without obstacles) [um].
    pub min_clearance_um: f64,
    pub collisions: bool,
    /// Length of the true trajectory until it reached the target [um].
    pub path_length_um: f64,
    /// The last third of the run moved less than 50 um while not at the target.
    pub stuck: bool,
    /// The plan's own length and the follower time it predicts (A* runs).
    pub planned_length_um: Option<f64>,
    pub predicted_time_s: Option<f64>,
}

/// What a run measured, by task.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
#[serde(tag = "task", rename_all = "snake_case")]
pub enum TaskMetrics {
    Step(StepResult),
    Follow(FollowResult),
    Plan(PlanResult),
}

/// Everything one run measured.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct RunMetrics {
    /// Ticks the tracker reported the bead lost.
    pub lost_ticks: f64,
    /// A fault ended the run early.
    pub faulted: bool,
    pub task: TaskMetrics,
}

impl RunMetrics {
    pub fn step(&self) -> Option<&StepResult> {
        match &self.task {
            TaskMetrics::Step(s) => Some(s),
            _ => None,
        }
    }

    pub fn follow(&self) -> Option<&FollowResult> {
        match &self.task {
            TaskMetrics::Follow(f) => Some(f),
            _ => None,
        }
    }

    pub fn plan(&self) -> Option<&PlanResult> {
        match &self.task {
            TaskMetrics::Plan(p) => Some(p),
            _ => None,
        }
    }

    /// Every metric by its name in the report and the JSON (units in the names; flags as 0 or
    /// 1; metrics a task does not have are left out).
    pub fn named(&self) -> Vec<(&'static str, f64)> {
        let flag = |b: bool| if b { 1.0 } else { 0.0 };
        let mut out = vec![
            ("lost_ticks", self.lost_ticks),
            ("faulted", flag(self.faulted)),
        ];
        match &self.task {
            TaskMetrics::Step(StepResult { truth: t, tracker }) => out.extend([
                ("mean_speed_um_s", t.speed_um_s),
                ("speed_x_um_s", t.speed_x_um_s),
                ("speed_y_um_s", t.speed_y_um_s),
                ("settling_time_s", t.settling_time_s),
                ("std_error_x_um", t.std_error_x_um),
                ("std_error_y_um", t.std_error_y_um),
                ("std_error_um", t.std_error_x_um.hypot(t.std_error_y_um)),
                ("max_error_x_um", t.max_error_x_um),
                ("max_error_y_um", t.max_error_y_um),
                ("max_error_um", t.max_error_x_um.max(t.max_error_y_um)),
                ("max_error_2d_um", t.max_error_2d_um),
                ("max_overshoot_um", t.max_overshoot_um),
                ("tracker_settling_time_s", tracker.settling_time_s),
                ("tracker_std_error_x_um", tracker.std_error_x_um),
                ("tracker_std_error_y_um", tracker.std_error_y_um),
                ("tracker_max_error_x_um", tracker.max_error_x_um),
                ("tracker_max_error_y_um", tracker.max_error_y_um),
                ("tracker_max_error_2d_um", tracker.max_error_2d_um),
            ]),
            TaskMetrics::Follow(f) => {
                out.extend([
                    ("mean_speed_um_s", f.mean_speed_um_s),
                    ("speed_to_limit", f.speed_to_limit),
                    ("accurate_speed_um_s", f.accurate_speed_um_s),
                    ("mean_limit_speed_um_s", f.mean_limit_speed_um_s),
                    ("rms_cross_track_um", f.rms_cross_track_um),
                    ("max_cross_track_um", f.max_cross_track_um),
                    ("rms_shape_error_um", f.rms_shape_error_um),
                    ("max_shape_error_um", f.max_shape_error_um),
                    ("tracker_rms_cross_track_um", f.tracker_rms_cross_track_um),
                    ("tracker_max_cross_track_um", f.tracker_max_cross_track_um),
                    ("tracker_rms_shape_error_um", f.tracker_rms_shape_error_um),
                    ("current_jump_rms_a", f.current_jump_rms_a),
                    ("mean_force_efficiency", f.mean_force_efficiency),
                    ("wasted_current_fraction", f.wasted_current_fraction),
                ]);
                if let Some(v) = f.max_overshoot_um {
                    out.push(("max_overshoot_um", v));
                }
                if let Some(v) = f.max_corner_cut_um {
                    out.push(("max_corner_cut_um", v));
                }
            }
            TaskMetrics::Plan(p) => {
                out.extend([
                    ("reached", flag(p.reached)),
                    ("time_to_target_s", p.time_to_target_s),
                    ("final_distance_um", p.final_distance_um),
                    ("min_clearance_um", p.min_clearance_um),
                    ("collisions", flag(p.collisions)),
                    ("path_length_um", p.path_length_um),
                    ("stuck", flag(p.stuck)),
                ]);
                if let Some(v) = p.planned_length_um {
                    out.push(("planned_length_um", v));
                }
                if let Some(v) = p.predicted_time_s {
                    out.push(("predicted_time_s", v));
                }
            }
        }
        out
    }

    /// One metric by name.
    pub fn get(&self, name: &str) -> Option<f64> {
        self.named()
            .into_iter()
            .find(|(k, _)| *k == name)
            .map(|(_, v)| v)
    }
}

/// The accuracy band of `accurate_speed_um_s`: progress counts only this close to the path [um].
pub const ACCURATE_BAND_UM: f64 = 5.0;

/// A path run's metrics start this long after the start [s] (the bead gets going).
const FOLLOW_FROM_S: f64 = 2.0;

/// The plant's largest speed along a path [um/s]: `limit(p, tangent, medium)` at the path's
/// point `p` along its unit `tangent`, in the water `medium` the bead was in (the twin's truth:
/// a warmer water or water entrained by other beads lets it go faster, and the limit with it).
pub type LimitSpeed<'a> = dyn Fn(Vector2<f64>, Vector2<f64>, Medium) -> f64 + 'a;

/// A run's metrics for its task: `limit_um_s` is the plant's largest speed along the path
/// ([`LimitSpeed`]); `min_clearance_um` the closest the bead's edge came to an
/// obstacle's; `one_coil_n_per_a2` the force per A^2 of one coil alone at the centre.
pub fn run_metrics(
    experiment: &super::table::Experiment,
    s: &[Sample],
    duration_s: f64,
    min_clearance_um: f64,
    one_coil_n_per_a2: f64,
    limit_um_s: &LimitSpeed<'_>,
) -> RunMetrics {
    use super::table::Task;
    let lost_ticks = s.iter().filter(|x| x.lost).count() as f64;
    let task = match &experiment.task {
        Task::Step {
            target,
            steady_from_s,
        } => {
            let steady_from =
                steady_from_s.unwrap_or_else(|| (duration_s * 0.5).max(duration_s - 20.0));
            let of =
                |seen| step_metrics_seen(s, experiment.start_um, *target, 10.0, steady_from, seen);
            TaskMetrics::Step(StepResult {
                truth: of(Seen::Truth),
                tracker: of(Seen::Tracker),
            })
        }
        Task::Follow { path } => TaskMetrics::Follow(follow_result(
            experiment,
            path,
            s,
            duration_s,
            one_coil_n_per_a2,
            limit_um_s,
        )),
        Task::Potential { target, .. }
        | Task::Astar { target, .. }
        | Task::Combined { target, .. } => TaskMetrics::Plan(plan_result(
            experiment,
            *target,
            s,
            duration_s,
            min_clearance_um,
        )),
    };
    RunMetrics {
        lost_ticks,
        faulted: false,
        task,
    }
}

fn follow_result(
    experiment: &super::table::Experiment,
    path: &Path,
    s: &[Sample],
    duration_s: f64,
    one_coil_n_per_a2: f64,
    limit_um_s: &LimitSpeed<'_>,
) -> FollowResult {
    let from = FOLLOW_FROM_S;
    let commanded = |p: Vector2<f64>| path.distance_um(p);
    let shape = |p: Vector2<f64>| experiment.ideal.distance_um(p);
    // Progress along the commanded path, and what the plant allows along it at the same feet.
    let progress = progress_along(s, path, from, duration_s, ACCURATE_BAND_UM);
    let (mut along, mut accurate, mut at_limit, mut time) = (0.0, 0.0, 0.0, 0.0);
    let mut limits = Vec::with_capacity(progress.len());
    for p in &progress {
        let limit = limit_um_s(p.foot.point_um, p.foot.tangent, p.medium);
        along += p.along_um;
        if p.accurate {
            accurate += p.along_um;
        }
        if limit.is_finite() {
            at_limit += limit * p.dt_s;
            limits.push(limit);
        }
        time += p.dt_s;
    }
    let mean_limit = if limits.is_empty() {
        f64::NAN
    } else {
        limits.iter().sum::<f64>() / limits.len() as f64
    };
    let square = matches!(experiment.ideal, super::table::IdealShape::Polygon(_))
        && experiment.key.starts_with("square");
    // Allocation stability: how much the currents jump from tick to tick, and how often
    // large currents give little force (opposing coils cancelling, thesis appendix).
    let jumps: Vec<f64> = s
        .windows(2)
        .map(|w| {
            let a = [w[0].i_px_a, w[0].i_mx_a, w[0].i_py_a, w[0].i_my_a];
            let b = [w[1].i_px_a, w[1].i_mx_a, w[1].i_py_a, w[1].i_my_a];
            (0..4).map(|k| (a[k] - b[k]).abs()).fold(0.0, f64::max)
        })
        .collect();
    let rms_jump = (jumps.iter().map(|j| j * j).sum::<f64>() / jumps.len().max(1) as f64).sqrt();
    let driven: Vec<f64> = s
        .iter()
        .filter_map(|x| {
            let i2 = x.i_px_a.powi(2) + x.i_mx_a.powi(2) + x.i_py_a.powi(2) + x.i_my_a.powi(2);
            (i2 > 0.1).then(|| x.force_x_n.hypot(x.force_y_n) / (one_coil_n_per_a2 * i2))
        })
        .collect();
    let n = driven.len().max(1) as f64;
    FollowResult {
        mean_speed_um_s: mean_speed_um_s(s, path, from, duration_s),
        speed_to_limit: along / at_limit,
        accurate_speed_um_s: if time > 0.0 {
            accurate / time
        } else {
            f64::NAN
        },
        mean_limit_speed_um_s: mean_limit,
        rms_cross_track_um: rms_distance_seen_um(s, &commanded, from, duration_s, Seen::Truth),
        max_cross_track_um: max_distance_um(s, &commanded, from, duration_s, Seen::Truth),
        rms_shape_error_um: rms_distance_seen_um(s, &shape, from, duration_s, Seen::Truth),
        max_shape_error_um: max_distance_um(s, &shape, from, duration_s, Seen::Truth),
        tracker_rms_cross_track_um: rms_distance_seen_um(
            s,
            &commanded,
            from,
            duration_s,
            Seen::Tracker,
        ),
        tracker_max_cross_track_um: max_distance_um(s, &commanded, from, duration_s, Seen::Tracker),
        tracker_rms_shape_error_um: rms_distance_seen_um(
            s,
            &shape,
            from,
            duration_s,
            Seen::Tracker,
        ),
        max_overshoot_um: square.then(|| max_outside_um(s, path, from, duration_s)),
        max_corner_cut_um: square.then(|| max_inside_um(s, path, from, duration_s)),
        current_jump_rms_a: rms_jump,
        mean_force_efficiency: driven.iter().sum::<f64>() / n,
        wasted_current_fraction: driven.iter().filter(|e| **e < 0.2).count() as f64 / n,
    }
}

fn plan_result(
    experiment: &super::table::Experiment,
    target: Vector2<f64>,
    s: &[Sample],
    duration_s: f64,
    min_clearance_um: f64,
) -> PlanResult {
    let reached_at = s
        .iter()
        .find(|x| (x.truth() - target).norm() <= 30.0)
        .map(|x| x.t_s);
    let until = reached_at.unwrap_or(duration_s);
    let length: f64 = s
        .windows(2)
        .filter(|w| w[1].t_s <= until)
        .map(|w| (w[1].truth() - w[0].truth()).norm())
        .sum();
    // Stuck: the last third of the run moved less than 50 um while not at the target.
    let tail: Vec<&Sample> = s
        .iter()
        .filter(|x| x.t_s >= duration_s * 2.0 / 3.0)
        .collect();
    let span = tail
        .iter()
        .map(|x| (x.truth() - tail[0].truth()).norm())
        .fold(0.0, f64::max);
    PlanResult {
        reached: reached_at.is_some(),
        time_to_target_s: reached_at.unwrap_or(f64::NAN),
        final_distance_um: s.last().map_or(f64::NAN, |x| (x.truth() - target).norm()),
        min_clearance_um: if experiment.task.obstacles().is_empty() {
            f64::NAN
        } else {
            min_clearance_um
        },
        collisions: min_clearance_um < 0.0,
        path_length_um: length,
        stuck: reached_at.is_none() && span < 50.0,
        planned_length_um: None,
        predicted_time_s: None,
    }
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
            water_x_um_s: 0.0,
            water_y_um_s: 0.0,
            drag_ratio: 1.0,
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

    /// Issue 25: a bead that cuts inside the circle advances the arc of its nearest point
    /// faster than it moves (the old speed measure exceeded the plant's limit), but its
    /// progress along the path's tangent never exceeds its own speed; and progress counts as
    /// accurate only within 5 um of the path.
    #[test]
    fn cutting_inside_a_curve_earns_no_progress() {
        let circle = presets::circle(Vector2::zeros(), 600.0, 72);
        // 300 um/s along a circle of radius 580 (20 um inside) for 4 s, sampled at 100 Hz.
        let (r, v) = (580.0, 300.0);
        let samples: Vec<Sample> = (0..=400)
            .map(|k| {
                let t = k as f64 * 0.01;
                let a = v * t / r;
                at(t, Vector2::new(a.cos(), a.sin()) * r)
            })
            .collect();
        let arc_speed = mean_speed_um_s(&samples, &circle, 0.0, 4.0);
        assert!(arc_speed > v * 1.02, "the arc runs ahead: {arc_speed}");
        let progress = progress_along(&samples, &circle, 0.0, 4.0, ACCURATE_BAND_UM);
        let along: f64 = progress.iter().map(|p| p.along_um).sum();
        let time: f64 = progress.iter().map(|p| p.dt_s).sum();
        assert!(along / time <= v * 1.0001, "{}", along / time);
        assert!(along / time > v * 0.99);
        // 20 um off the path: none of it is accurate.
        assert!(progress.iter().all(|p| !p.accurate));
    }

    #[test]
    fn the_square_corner_cut_inwards_is_measured_beside_the_overshoot() {
        let square = presets::square(Vector2::zeros(), 1000.0);
        // Round the top-right corner inside, 30 um from both edges at the diagonal, and once
        // 12 um outside the right edge.
        let mut samples = vec![
            at(0.0, Vector2::new(400.0, 500.0)),
            at(0.1, Vector2::new(470.0, 470.0)),
            at(0.2, Vector2::new(500.0, 400.0)),
            at(0.3, Vector2::new(512.0, 0.0)),
        ];
        samples.push(at(0.4, Vector2::new(500.0, -100.0)));
        assert!((max_inside_um(&samples, &square, 0.0, 1.0) - 30.0).abs() < 1e-9);
        assert!((max_outside_um(&samples, &square, 0.0, 1.0) - 12.0).abs() < 1e-9);
    }

    #[test]
    fn the_steady_state_error_in_the_plane_is_beside_the_per_axis_ones() {
        let target = Vector2::new(100.0, 0.0);
        let mut samples: Vec<Sample> = (0..50)
            .map(|k| at(k as f64 * 0.1, target + Vector2::new(0.0, 0.5)))
            .collect();
        // The thesis's Table I: 4.7 um in x and 7.0 um in y, not at once here.
        samples.push(at(5.0, target + Vector2::new(4.7, 0.0)));
        samples.push(at(5.1, target + Vector2::new(3.0, 7.0)));
        samples.push(at(5.2, target));
        let m = step_metrics(&samples, Vector2::zeros(), target, 10.0, 1.0);
        assert!((m.max_error_x_um - 4.7).abs() < 1e-12 && (m.max_error_y_um - 7.0).abs() < 1e-12);
        assert!((m.max_error_2d_um - 3.0f64.hypot(7.0)).abs() < 1e-12);
        // From the tracker: the samples' estimate, here 1 um off in x throughout.
        let seen: Vec<Sample> = samples
            .iter()
            .map(|s| Sample {
                x_um: s.x_um + 1.0,
                ..*s
            })
            .collect();
        let t = step_metrics_seen(&seen, Vector2::zeros(), target, 10.0, 1.0, Seen::Tracker);
        assert!((t.max_error_x_um - 5.7).abs() < 1e-12);
    }
}
