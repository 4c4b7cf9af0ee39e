//! The excitation that field self-calibration ([`super::field_identification`]) fits: which
//! currents where, and the run that turns a tracked bead's positions under them into velocity
//! samples. Pure: the run is a state machine fed the loop time and the tracker's measured
//! position each frame, answering what the loop should do next (hold a point, apply currents,
//! done); the twin's driver (`experiments::field_run`) and, later, the server's loop feed it.
//!
//! # The pattern
//! At every point of a grid over the camera view, each coil alone at both signs and each pair
//! of coils with equal and opposite signs, all at `current_fraction` of the current limit
//! (never beyond it). The force is a quadratic form of the currents (F_k = I^T Q_k I,
//! `BeadModel::force_matrices`), so negating all currents of a pattern gives the same force:
//! the singles' two signs are a repeat (they average the drift), and a pair's (-, -) and (-, +)
//! are its (+, +) and (+, -), so those are not run again. A single coil's pattern excites its
//! own gain, offset and tilt (its field's shape and direction where the bead is); a pair's
//! excites the cross terms b_i . b_j between two coils, which carry their relative turn and
//! gain. The grid makes every parameter act differently at different points (an offset along
//! a coil's axis changes its field's strength with distance, one across it the field's
//! direction), so one position is not enough, and the fit says so by name.
//!
//! # A sample
//! The water drifts (the twin's default: 15 um/s, correlated over 3 s), as much as a tenth of the
//! bead's speed under one coil, and changes within a second. So every pulse is bracketed by two
//! rest windows with the coils at zero, and the pulse's sample is its velocity minus the mean of
//! the two rests' (the drift at the pulse, interpolated). Each window skips `settle_s` after
//! the currents change (the actuation delay, the exposure and two frames) and then fits a
//! straight line to the measured positions over `window_s`: the slope is the velocity, the
//! position the mean. A pulse that drives the bead more than `return_radius_um` from its grid
//! point is followed by a hold back to the point (and a fresh rest).

use nalgebra::Vector2;
use serde::Serialize;

use super::field_identification::VelocitySample;
use crate::physics::Currents;

/// How the excitation is laid out and measured.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct ExcitationSettings {
    /// Grid points across and up the view. Default 3 x 3.
    pub grid: [usize; 2],
    /// The part of the view (centred) the grid spans. Default 0.7.
    pub view_fraction: f64,
    /// Each driven coil's current as a fraction of the limit, in (0, 1]. Default 1.
    pub current_fraction: f64,
    /// Time skipped after each change of currents before a window starts [s].
    pub settle_s: f64,
    /// Length of a measuring window [s]. Default 0.2.
    pub window_s: f64,
    /// Near enough to a grid point to start [um]. Default 10.
    pub arrive_um: f64,
    /// Start anyway after holding this long [s]. Default 4.
    pub arrive_timeout_s: f64,
    /// Go back to the grid point when a pulse left the bead farther than this [um]. Default 100.
    pub return_radius_um: f64,
    /// Smallest sigma given to a sample [um/s] (what the drift's interpolation leaves).
    /// Default 1.
    pub min_sigma_um_s: f64,
}

impl ExcitationSettings {
    /// The defaults, with `settle_s` from the loop's timing: the actuation delay and the
    /// exposure, plus two frames (the action decided after a frame acts from the next tick on,
    /// and one frame of margin).
    pub fn for_loop(rate_hz: f64, actuation_delay_s: f64, exposure_s: f64) -> Self {
        ExcitationSettings {
            grid: [3, 3],
            view_fraction: 0.7,
            current_fraction: 1.0,
            settle_s: actuation_delay_s + exposure_s + 2.0 / rate_hz,
            window_s: 0.2,
            arrive_um: 10.0,
            arrive_timeout_s: 4.0,
            return_radius_um: 100.0,
            min_sigma_um_s: 1.0,
        }
    }
}

/// Why an excitation cannot be laid out.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum ExcitationError {
    #[error("current_fraction must be in (0, 1] (a fraction of coils.max_current_a), got {0}")]
    CurrentFraction(f64),
    #[error("grid must have at least one point each way, got {0} x {1}")]
    Grid(usize, usize),
    #[error("view_fraction must be in (0, 1], got {0}")]
    ViewFraction(f64),
    #[error("{0} must be a positive time, got {1}")]
    Time(&'static str, f64),
}

/// The currents of one point's excitation (module doc): each coil alone at +I and -I, then
/// each pair at (+I, +I) and (+I, -I); I = `current_fraction` x `limit_a`.
pub fn excitation_patterns(
    limit_a: f64,
    current_fraction: f64,
) -> Result<Vec<Currents>, ExcitationError> {
    if !(current_fraction > 0.0 && current_fraction <= 1.0) {
        return Err(ExcitationError::CurrentFraction(current_fraction));
    }
    let i = limit_a * current_fraction;
    let one = |coil: usize, value: f64| {
        let mut c = [0.0; 4];
        c[coil] = value;
        Currents(c)
    };
    // Opposite coils one after the other, so consecutive pulses pull the bead back and forth.
    let mut out = Vec::new();
    for sign in [1.0, -1.0] {
        for coil in 0..4 {
            out.push(one(coil, sign * i));
        }
    }
    for a in 0..4 {
        for b in a + 1..4 {
            for sign in [1.0, -1.0] {
                let mut c = [0.0; 4];
                c[a] = i;
                c[b] = sign * i;
                out.push(Currents(c));
            }
        }
    }
    Ok(out)
}

/// One pulse of the schedule: hold near `position_um`, apply `currents`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct ExcitationStep {
    pub position_um: Vector2<f64>,
    pub currents: Currents,
}

/// The whole schedule over `view_um` (lower-left, upper-right corners [um]): the grid points in
/// a serpentine, every pattern at each.
pub fn excitation_schedule(
    view_um: (Vector2<f64>, Vector2<f64>),
    limit_a: f64,
    settings: &ExcitationSettings,
) -> Result<Vec<ExcitationStep>, ExcitationError> {
    let [nx, ny] = settings.grid;
    if nx == 0 || ny == 0 {
        return Err(ExcitationError::Grid(nx, ny));
    }
    if !(settings.view_fraction > 0.0 && settings.view_fraction <= 1.0) {
        return Err(ExcitationError::ViewFraction(settings.view_fraction));
    }
    for (name, t) in [
        ("settle_s", settings.settle_s),
        ("window_s", settings.window_s),
        ("arrive_timeout_s", settings.arrive_timeout_s),
    ] {
        if !(t.is_finite() && t > 0.0) {
            return Err(ExcitationError::Time(name, t));
        }
    }
    let patterns = excitation_patterns(limit_a, settings.current_fraction)?;
    let (lo, hi) = view_um;
    let centre = (lo + hi) * 0.5;
    let half = (hi - lo) * 0.5 * settings.view_fraction;
    let at = |k: usize, n: usize| {
        if n == 1 {
            0.0
        } else {
            -1.0 + 2.0 * k as f64 / (n - 1) as f64
        }
    };
    let mut out = Vec::new();
    for iy in 0..ny {
        for jx in 0..nx {
            let ix = if iy % 2 == 0 { jx } else { nx - 1 - jx };
            let p = centre + Vector2::new(half.x * at(ix, nx), half.y * at(iy, ny));
            out.extend(patterns.iter().map(|&currents| ExcitationStep {
                position_um: p,
                currents,
            }));
        }
    }
    Ok(out)
}

/// What the loop should do this frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum ExcitationAction {
    /// Hold the bead at this point (the controller, mode hold).
    HoldAt(Vector2<f64>),
    /// Apply these currents, no controller (zero: a rest window).
    Apply(Currents),
    /// The schedule is through.
    Done,
}

/// A window's positions, and the velocity they give.
#[derive(Clone, Debug, Default)]
struct Window {
    points: Vec<(f64, Vector2<f64>)>,
}

/// A straight-line fit of a window: its slope, mean position and the slope's sigma.
#[derive(Clone, Copy, Debug)]
struct Motion {
    velocity_um_s: Vector2<f64>,
    position_um: Vector2<f64>,
    sigma_um_s: f64,
}

impl Window {
    fn motion(&self) -> Option<Motion> {
        let n = self.points.len();
        if n < 3 {
            return None;
        }
        let t_mean = self.points.iter().map(|(t, _)| t).sum::<f64>() / n as f64;
        let p_mean = self.points.iter().fold(Vector2::zeros(), |a, (_, p)| a + p) / n as f64;
        let stt: f64 = self.points.iter().map(|(t, _)| (t - t_mean).powi(2)).sum();
        if stt <= 0.0 {
            return None;
        }
        let slope = self.points.iter().fold(Vector2::zeros(), |a, (t, p)| {
            a + (p - p_mean) * (t - t_mean)
        }) / stt;
        let rss: f64 = self
            .points
            .iter()
            .map(|(t, p)| (p - (p_mean + slope * (t - t_mean))).norm_squared())
            .sum();
        // Per component: the residual variance over 2 (n - 2) degrees of freedom.
        let sigma = (rss / (2.0 * (n as f64 - 2.0)).max(1.0) / stt).sqrt();
        Some(Motion {
            velocity_um_s: slope,
            position_um: p_mean,
            sigma_um_s: sigma,
        })
    }
}

#[derive(Clone, Debug)]
enum Phase {
    /// Holding towards step `index`'s point since `since_s`; `inside` frames near it.
    Arriving { since_s: f64, inside: usize },
    /// Coils at zero since `started_s`.
    Rest { started_s: f64, window: Window },
    /// Step `index`'s currents since `started_s`.
    Pulse { started_s: f64, window: Window },
}

/// The excitation run (module doc): feed it every frame's time and measured position.
#[derive(Clone, Debug)]
pub struct ExcitationRun {
    schedule: Vec<ExcitationStep>,
    settings: ExcitationSettings,
    /// The step being worked on.
    index: usize,
    phase: Option<Phase>,
    /// The rest just before the pulse under way.
    rest_before: Option<Motion>,
    /// The pulse waiting for its rest after.
    pulse: Option<(Motion, Currents)>,
    samples: Vec<VelocitySample>,
    /// Pulses that gave no sample (the bead not seen in a window).
    dropped: usize,
}

impl ExcitationRun {
    pub fn new(schedule: Vec<ExcitationStep>, settings: ExcitationSettings) -> Self {
        ExcitationRun {
            schedule,
            settings,
            index: 0,
            phase: None,
            rest_before: None,
            pulse: None,
            samples: Vec::new(),
            dropped: 0,
        }
    }

    /// The samples so far.
    pub fn samples(&self) -> &[VelocitySample] {
        &self.samples
    }

    /// Pulses that gave no sample.
    pub fn dropped(&self) -> usize {
        self.dropped
    }

    /// Steps done and in all.
    pub fn progress(&self) -> (usize, usize) {
        (self.index.min(self.schedule.len()), self.schedule.len())
    }

    /// What to do at `time_s`, the bead measured at `measured_um` (`None`: not seen).
    pub fn update(&mut self, time_s: f64, measured_um: Option<Vector2<f64>>) -> ExcitationAction {
        let s = self.settings;
        // After the last pulse only its rest is left to measure.
        let step = self.schedule.get(self.index).copied();
        let last_rest = matches!(self.phase, Some(Phase::Rest { .. })) && self.pulse.is_some();
        if step.is_none() && !last_rest {
            return ExcitationAction::Done;
        }
        let step = step.unwrap_or(ExcitationStep {
            position_um: Vector2::zeros(),
            currents: Currents::ZERO,
        });
        let phase = self.phase.take().unwrap_or(Phase::Arriving {
            since_s: time_s,
            inside: 0,
        });
        let in_window = |started_s: f64| {
            time_s >= started_s + s.settle_s && time_s <= started_s + s.settle_s + s.window_s
        };
        let window_over = |started_s: f64| time_s > started_s + s.settle_s + s.window_s;
        let (next, action) = match phase {
            Phase::Arriving { since_s, inside } => {
                let near =
                    measured_um.is_some_and(|p| (p - step.position_um).norm() <= s.arrive_um);
                let inside = if near { inside + 1 } else { 0 };
                if inside >= 3 || time_s - since_s >= s.arrive_timeout_s {
                    self.rest_before = None;
                    self.pulse = None;
                    (
                        Phase::Rest {
                            started_s: time_s,
                            window: Window::default(),
                        },
                        ExcitationAction::Apply(Currents::ZERO),
                    )
                } else {
                    (
                        Phase::Arriving { since_s, inside },
                        ExcitationAction::HoldAt(step.position_um),
                    )
                }
            }
            Phase::Rest {
                started_s,
                mut window,
            } => {
                if let (true, Some(p)) = (in_window(started_s), measured_um) {
                    window.points.push((time_s, p));
                }
                if !window_over(started_s) {
                    (
                        Phase::Rest { started_s, window },
                        ExcitationAction::Apply(Currents::ZERO),
                    )
                } else {
                    let rest = window.motion();
                    self.finish_pulse(rest);
                    self.rest_before = rest;
                    self.decide_after_rest(time_s, measured_um)
                }
            }
            Phase::Pulse {
                started_s,
                mut window,
            } => {
                if let (true, Some(p)) = (in_window(started_s), measured_um) {
                    window.points.push((time_s, p));
                }
                if !window_over(started_s) {
                    (
                        Phase::Pulse { started_s, window },
                        ExcitationAction::Apply(step.currents),
                    )
                } else {
                    match window.motion() {
                        Some(m) => self.pulse = Some((m, step.currents)),
                        None => self.dropped += 1,
                    }
                    self.index += 1;
                    (
                        Phase::Rest {
                            started_s: time_s,
                            window: Window::default(),
                        },
                        ExcitationAction::Apply(Currents::ZERO),
                    )
                }
            }
        };
        self.phase = Some(next);
        action
    }

    /// The pulse waiting for `rest_after`: its sample, the drift interpolated from the two rests.
    fn finish_pulse(&mut self, rest_after: Option<Motion>) {
        let Some((pulse, currents)) = self.pulse.take() else {
            return;
        };
        let (Some(before), Some(after)) = (self.rest_before, rest_after) else {
            self.dropped += 1;
            return;
        };
        let drift = (before.velocity_um_s + after.velocity_um_s) * 0.5;
        let v = pulse.velocity_um_s - drift;
        let sigma = (pulse.sigma_um_s.powi(2)
            + 0.25 * (before.sigma_um_s.powi(2) + after.sigma_um_s.powi(2)))
        .sqrt()
        .max(self.settings.min_sigma_um_s);
        self.samples.push(VelocitySample {
            position_um: [pulse.position_um.x, pulse.position_um.y],
            currents_a: currents.0,
            velocity_um_s: [v.x, v.y],
            sigma_um_s: sigma,
        });
    }

    /// After a rest: done, the next pulse here, or a hold back to the next step's point.
    fn decide_after_rest(
        &mut self,
        time_s: f64,
        measured_um: Option<Vector2<f64>>,
    ) -> (Phase, ExcitationAction) {
        let Some(step) = self.schedule.get(self.index).copied() else {
            return (
                Phase::Arriving {
                    since_s: time_s,
                    inside: 0,
                },
                ExcitationAction::Done,
            );
        };
        let close = measured_um
            .is_some_and(|p| (p - step.position_um).norm() <= self.settings.return_radius_um);
        if close && self.rest_before.is_some() {
            (
                Phase::Pulse {
                    started_s: time_s,
                    window: Window::default(),
                },
                ExcitationAction::Apply(step.currents),
            )
        } else {
            (
                Phase::Arriving {
                    since_s: time_s,
                    inside: 0,
                },
                ExcitationAction::HoldAt(step.position_um),
            )
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_patterns_drive_every_coil_and_pair_within_the_limit() {
        let p = excitation_patterns(0.8, 1.0).unwrap();
        assert_eq!(p.len(), 8 + 12);
        assert!(p.iter().all(|c| c.max_abs() <= 0.8));
        for coil in 0..4 {
            assert!(p.iter().any(|c| c.0[coil] > 0.0) && p.iter().any(|c| c.0[coil] < 0.0));
        }
        for a in 0..4 {
            for b in a + 1..4 {
                assert!(p.iter().any(|c| c.0[a] * c.0[b] > 0.0));
                assert!(p.iter().any(|c| c.0[a] * c.0[b] < 0.0));
            }
        }
        assert_eq!(
            excitation_patterns(0.8, 1.5),
            Err(ExcitationError::CurrentFraction(1.5))
        );
    }

    /// A bead that moves at a known velocity per pattern, plus a drift ramp: the run's samples
    /// are those velocities, the drift taken out.
    #[test]
    fn the_run_measures_each_pulse_against_its_rests() {
        let settings = ExcitationSettings {
            grid: [1, 1],
            return_radius_um: 1e9,
            ..ExcitationSettings::for_loop(30.0, 0.038, 0.01)
        };
        let schedule = excitation_schedule(
            (Vector2::new(-100.0, -100.0), Vector2::new(100.0, 100.0)),
            0.8,
            &settings,
        )
        .unwrap();
        let velocity = |c: &Currents| Vector2::new(100.0 * c.0[0] - 50.0 * c.0[1], 30.0 * c.0[2]);
        let mut run = ExcitationRun::new(schedule.clone(), settings);
        let (mut p, mut t) = (Vector2::new(0.0, 0.0), 0.0);
        let dt = 1.0 / 30.0;
        for _ in 0..10_000 {
            let applied = match run.update(t, Some(p)) {
                ExcitationAction::Done => break,
                ExcitationAction::HoldAt(_) => Currents::ZERO,
                ExcitationAction::Apply(c) => c,
            };
            // Drift growing slowly in time (a linear ramp is interpolated exactly).
            let drift = Vector2::new(2.0 + 0.5 * t, -1.0);
            p += (velocity(&applied) + drift) * dt;
            t += dt;
        }
        assert_eq!(run.samples().len(), schedule.len(), "{}", run.dropped());
        for (s, step) in run.samples().iter().zip(&schedule) {
            let want = velocity(&step.currents);
            assert!(
                (Vector2::new(s.velocity_um_s[0], s.velocity_um_s[1]) - want).norm() < 0.3,
                "{s:?} vs {want}"
            );
        }
    }
}
