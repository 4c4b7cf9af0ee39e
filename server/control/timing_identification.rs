//! Identifying the actuation delay and the exposure from the bead's response to a known
//! excitation (issue 26, item 2).
//!
//! The loop commands a force at each frame's timestamp `t_j` (the exposure's end); it acts on
//! the bead from `t_j + d` (`d`: readout, processing, the serial link, the amplifiers, as
//! `estimator.actuation_delay_s`) and reaches it through a first-order lag `tau` (coil L/R and
//! the bead's velocity time constant, known from the rig). The bead is overdamped (PHYSICS.md),
//! so its position is
//!
//! `p(t) = D(t) + g X(t - d)`,  `X(t) = integral of y`,  `tau y' = u - y`
//!
//! with `u` the model's velocity for the commanded force (piecewise constant) [um/s], `g` the
//! force gain and `D` the water's drift, which wanders over seconds (a spline: piecewise
//! quadratic with a knot every half second, smooth where a delay moves sharp turns). The
//! tracker measures the smear's middle, the mean over the exposure `e` ending at the timestamp:
//!
//! `z_k = D(t_k) + g (W(t_k - d) - W(t_k - d - e)) / e`,  `W = integral of X`
//!
//! (with `g` a 2x2 in the fit: a field that turns the force as well as scaling it). For a given
//! (d, e) this is linear in (D, g): least squares, the spline projected out once. The residual
//! over (d, e)
//! is searched on a grid and refined; each parameter's 95 % interval is where its profile
//! (the residual minimised over the other) stays within `3.84 sigma^2` of the minimum (the
//! profile-likelihood interval, chi-square with one degree of freedom).
//!
//! **What the data can tell**: a switch of force that falls outside every exposure shifts all
//! later positions by the same amount whether it came `e / 2` later or the exposure was `e`
//! longer, so the delay and the exposure are told apart only by the frames whose exposure a
//! switch falls into. When the exposure's interval is wider than `exposure_tolerance_s`, the
//! exposure is refused by name (kept as configured) and the delay is the one that goes with
//! the configured exposure — the pair the estimator needs (it subtracts the smear's lag
//! with the exposure it is told of). `u`, `X` and `W` are integrated in closed form.
//!
//! Pure: nalgebra only; no clock, no I/O.

use nalgebra::{DMatrix, Matrix2, Vector2};

/// A frame: its timestamp (the exposure's end) [s] and the tracker's position [um].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TimingFrame {
    pub t_s: f64,
    pub z_um: Vector2<f64>,
}

/// A command: computed at the frame of timestamp `t_s`, the model's velocity of the force it
/// asks for [um/s], held until the next command. Before the first, none (zero).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TimingCommand {
    pub t_s: f64,
    pub u_um_s: Vector2<f64>,
}

/// The search's bounds and tolerances.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TimingSearch {
    /// Largest delay looked for [s].
    pub max_delay_s: f64,
    /// Largest exposure looked for [s].
    pub max_exposure_s: f64,
    /// The first-order lag between a command and the bead's velocity [s].
    pub input_lag_s: f64,
    /// The exposure the camera is set to, used when the data cannot tell it [s].
    pub configured_exposure_s: f64,
    /// The exposure is refused when its 95 % interval is wider than this [s].
    pub exposure_tolerance_s: f64,
    /// The delay is refused when its 95 % interval is wider than this [s].
    pub delay_tolerance_s: f64,
}

/// What the fit found.
#[derive(Clone, Debug, PartialEq)]
pub struct TimingFit {
    /// Exposure-to-actuation delay [s].
    pub delay_s: f64,
    /// Its 95 % interval [s].
    pub delay_interval_s: [f64; 2],
    /// The exposure: identified, or the configured one when refused [s].
    pub exposure_s: f64,
    /// Its 95 % interval over the searched range [s].
    pub exposure_interval_s: [f64; 2],
    /// Why the exposure is the configured one, naming it; `None` when identified.
    pub exposure_refused: Option<String>,
    /// The bead's speed over the model's, fitted beside (the mean of the fitted 2x2's
    /// diagonal; not the online identification's).
    pub gain: f64,
    /// The drift fitted beside [um/s].
    pub drift_um_s: Vector2<f64>,
    /// RMS position residual at the fit, and with the delay and exposure it was told [um].
    pub rms_residual_um: f64,
    pub rms_residual_told_um: Option<f64>,
    /// Frames used, and those left out as outliers (beyond six robust sigmas of the first
    /// fit: another bead picked up, a jump of the tracker).
    pub frames: usize,
    pub left_out: usize,
}

#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum TimingError {
    #[error("timing identification: {0} frames, at least 20 are needed")]
    TooFewFrames(usize),
    #[error("timing identification: the commands never changed: nothing to time")]
    NoExcitation,
    #[error("timing identification: frame and command times must be finite and increasing")]
    BadTimes,
    #[error("timing identification: the delay is not determined by this response (best {:.1} ms, 95 % interval {:.1}..{:.1} ms, wider than {:.1} ms); move the bead faster or longer", .best_s * 1e3, .interval_s[0] * 1e3, .interval_s[1] * 1e3, .tolerance_s * 1e3)]
    DelayNotDetermined {
        best_s: f64,
        interval_s: [f64; 2],
        tolerance_s: f64,
    },
}

/// One command's piece: its start time [s], u [um/s], and at its start the lagged velocity y
/// [um/s], X [um] and W [um s].
type Piece = (f64, Vector2<f64>, Vector2<f64>, Vector2<f64>, Vector2<f64>);

/// The closed-form integrals of the commanded velocity through the lag, with no delay.
struct Integrals {
    pieces: Vec<Piece>,
    tau: f64,
}

impl Integrals {
    fn new(commands: &[TimingCommand], tau: f64) -> Self {
        let tau = tau.max(0.0);
        let mut pieces = Vec::with_capacity(commands.len());
        let (mut y, mut x, mut w) = (Vector2::zeros(), Vector2::zeros(), Vector2::zeros());
        for (k, c) in commands.iter().enumerate() {
            pieces.push((c.t_s, c.u_um_s, y, x, w));
            if let Some(next) = commands.get(k + 1) {
                let s = next.t_s - c.t_s;
                let (ny, nx, nw) = Self::advance(c.u_um_s, y, x, w, s, tau);
                (y, x, w) = (ny, nx, nw);
            }
        }
        Integrals { pieces, tau }
    }

    /// y, X and W after `s` seconds of `u` from (y, x, w).
    fn advance(
        u: Vector2<f64>,
        y: Vector2<f64>,
        x: Vector2<f64>,
        w: Vector2<f64>,
        s: f64,
        tau: f64,
    ) -> (Vector2<f64>, Vector2<f64>, Vector2<f64>) {
        let d = y - u;
        if tau <= 0.0 {
            // No lag: y jumps to u.
            return (u, x + u * s, w + x * s + u * (s * s / 2.0));
        }
        let decay = (-s / tau).exp();
        let ny = u + d * decay;
        let nx = x + u * s + d * (tau * (1.0 - decay));
        let nw = w + x * s + u * (s * s / 2.0) + d * (tau * (s - tau * (1.0 - decay)));
        (ny, nx, nw)
    }

    /// (X, W) at `t` (zero before the first command).
    fn at(&self, t: f64) -> (Vector2<f64>, Vector2<f64>) {
        let k = self.pieces.partition_point(|p| p.0 <= t);
        if k == 0 {
            return (Vector2::zeros(), Vector2::zeros());
        }
        let (t0, u, y, x, w) = self.pieces[k - 1];
        let (_, nx, nw) = Self::advance(u, y, x, w, t - t0, self.tau);
        (nx, nw)
    }

    /// The mean of X over the exposure `e` ending at `t` (X at `t` for no exposure).
    fn exposure_mean(&self, t: f64, e: f64) -> Vector2<f64> {
        if e < 1e-7 {
            return self.at(t).0;
        }
        (self.at(t).1 - self.at(t - e).1) / e
    }
}

/// Knot spacing of the drift's spline [s]: the water's drift wanders (an Ornstein-Uhlenbeck
/// velocity with a correlation time of seconds, PHYSICS.md), so over a run of seconds it is no
/// constant; a smooth position (piecewise quadratic, continuous velocity) with a knot every
/// half second follows it, and cannot follow the sharp turns a delay moves.
const DRIFT_KNOT_S: f64 = 0.5;

/// The least squares of a response at a given delay and exposure: positions = the drift's
/// spline + M X, with M the gain as a 2x2 (a field whose coils are off, tilted or unequal
/// turns the force, PHYSICS.md: ~5 deg; a scalar would leave that turn in the residual, where
/// it widens every interval). The spline does not depend on (d, e), so it is projected out once
/// (a QR of its basis); each (d, e) then solves two 2-parameter problems.
struct Regression<'a> {
    frames: &'a [TimingFrame],
    integrals: &'a Integrals,
    /// Orthonormal basis of the drift's spline over the frames (n x k).
    q: DMatrix<f64>,
    /// The positions with the spline projected out (n x 2).
    z: DMatrix<f64>,
}

/// What a fit at one (d, e) gives.
struct Solved {
    ssr: f64,
    gain: Matrix2<f64>,
    /// Each frame's residual [um].
    residuals: Vec<Vector2<f64>>,
    /// The drift's mean velocity over the run [um/s].
    drift_um_s: Vector2<f64>,
}

impl<'a> Regression<'a> {
    fn new(frames: &'a [TimingFrame], integrals: &'a Integrals) -> Option<Self> {
        let n = frames.len();
        if n < 2 {
            return None;
        }
        let (t0, t1) = (frames[0].t_s, frames[n - 1].t_s);
        let knots: Vec<f64> = (1..)
            .map(|k| t0 + k as f64 * DRIFT_KNOT_S)
            .take_while(|&k| k < t1)
            .collect();
        let k = 3 + knots.len();
        if n <= k + 4 {
            return None;
        }
        let basis = DMatrix::from_fn(n, k, |i, j| {
            let t = frames[i].t_s - t0;
            match j {
                0 => 1.0,
                1 => t,
                2 => t * t,
                _ => (frames[i].t_s - knots[j - 3]).max(0.0).powi(2),
            }
        });
        let q = basis.qr().q();
        let raw = DMatrix::from_fn(n, 2, |i, j| frames[i].z_um[j]);
        let z = &raw - &q * (q.transpose() * &raw);
        Some(Regression {
            frames,
            integrals,
            q,
            z,
        })
    }

    fn dof(&self) -> f64 {
        (2 * self.frames.len())
            .saturating_sub(2 * self.q.ncols() + 4 + 2)
            .max(1) as f64
    }

    fn solve(&self, d: f64, e: f64) -> Option<Solved> {
        let n = self.frames.len();
        let raw = DMatrix::from_fn(n, 2, |i, j| {
            self.integrals.exposure_mean(self.frames[i].t_s - d, e)[j]
        });
        let x = &raw - &self.q * (self.q.transpose() * &raw);
        let xtx = Matrix2::new(
            x.column(0).dot(&x.column(0)),
            x.column(0).dot(&x.column(1)),
            x.column(1).dot(&x.column(0)),
            x.column(1).dot(&x.column(1)),
        );
        let inv = xtx.try_inverse()?;
        let mut gain = Matrix2::zeros();
        for axis in 0..2 {
            let zc = self.z.column(axis);
            let xtz = Vector2::new(x.column(0).dot(&zc), x.column(1).dot(&zc));
            let row = inv * xtz;
            gain[(axis, 0)] = row.x;
            gain[(axis, 1)] = row.y;
        }
        let mut residuals = Vec::with_capacity(n);
        let mut ssr = 0.0;
        for i in 0..n {
            let xi = Vector2::new(x[(i, 0)], x[(i, 1)]);
            let r = Vector2::new(self.z[(i, 0)], self.z[(i, 1)]) - gain * xi;
            ssr += r.norm_squared();
            residuals.push(r);
        }
        // The drift: what is left of the raw positions after the gain's motion, on the spline.
        let full = DMatrix::from_fn(n, 2, |i, j| {
            let xi = Vector2::new(raw[(i, 0)], raw[(i, 1)]);
            self.frames[i].z_um[j] - (gain * xi)[j]
        });
        let fitted = &self.q * (self.q.transpose() * &full);
        let span = self.frames[n - 1].t_s - self.frames[0].t_s;
        let drift_um_s = Vector2::new(
            fitted[(n - 1, 0)] - fitted[(0, 0)],
            fitted[(n - 1, 1)] - fitted[(0, 1)],
        ) / span.max(1e-9);
        Some(Solved {
            ssr,
            gain,
            residuals,
            drift_um_s,
        })
    }

    fn ssr(&self, d: f64, e: f64) -> f64 {
        self.solve(d, e).map_or(f64::INFINITY, |s| s.ssr)
    }
}

/// The 95 % profile interval of the grid's parameter: where `profile` stays within
/// `threshold` of its minimum.
fn interval(grid: &[f64], profile: &[f64], threshold: f64) -> [f64; 2] {
    let min = profile.iter().copied().fold(f64::INFINITY, f64::min);
    let inside: Vec<f64> = grid
        .iter()
        .zip(profile)
        .filter(|(_, &p)| p <= min + threshold)
        .map(|(&g, _)| g)
        .collect();
    // The grid's resolution is part of the interval.
    [
        inside
            .first()
            .map_or(f64::NAN, |v| (v - GRID_S / 2.0).max(0.0)),
        inside.last().map_or(f64::NAN, |v| v + GRID_S / 2.0),
    ]
}

/// Golden-section search of `f` on [a, b].
fn golden(mut a: f64, mut b: f64, f: impl Fn(f64) -> f64) -> f64 {
    let r = (5f64.sqrt() - 1.0) / 2.0;
    let (mut c, mut d) = (b - r * (b - a), a + r * (b - a));
    let (mut fc, mut fd) = (f(c), f(d));
    for _ in 0..40 {
        if fc < fd {
            b = d;
            (d, fd) = (c, fc);
            c = b - r * (b - a);
            fc = f(c);
        } else {
            a = c;
            (c, fc) = (d, fd);
            d = a + r * (b - a);
            fd = f(d);
        }
    }
    (a + b) / 2.0
}

const GRID_S: f64 = 0.5e-3;

/// Fit the delay and exposure of `frames` (the response) to `commands` (the excitation).
/// `told` is the (delay, exposure) the loop runs with, for the residual before.
pub fn fit_timing(
    frames: &[TimingFrame],
    commands: &[TimingCommand],
    search: &TimingSearch,
    told: Option<(f64, f64)>,
) -> Result<TimingFit, TimingError> {
    if frames.len() < 20 {
        return Err(TimingError::TooFewFrames(frames.len()));
    }
    fn increasing(times: impl Iterator<Item = f64>) -> bool {
        let mut last = f64::NEG_INFINITY;
        for x in times {
            if !(x.is_finite() && x > last) {
                return false;
            }
            last = x;
        }
        true
    }
    if !increasing(frames.iter().map(|f| f.t_s))
        || !increasing(commands.iter().map(|c| c.t_s))
        || frames
            .iter()
            .any(|f| !(f.z_um.x.is_finite() && f.z_um.y.is_finite()))
        || commands
            .iter()
            .any(|c| !(c.u_um_s.x.is_finite() && c.u_um_s.y.is_finite()))
    {
        return Err(TimingError::BadTimes);
    }
    if commands
        .windows(2)
        .all(|w| (w[1].u_um_s - w[0].u_um_s).norm() < 1e-9)
        && commands.first().is_none_or(|c| c.u_um_s.norm() < 1e-9)
    {
        return Err(TimingError::NoExcitation);
    }
    let integrals = Integrals::new(commands, search.input_lag_s);
    let regression =
        Regression::new(frames, &integrals).ok_or(TimingError::TooFewFrames(frames.len()))?;
    let first = search_timing(&regression, search);
    // A wrong bead picked up for a frame (another bead in view), a jump of the tracker: frames
    // beyond six robust standard deviations of the first fit's residuals are left out and the
    // search runs again on the rest (a trimmed least squares).
    let residuals: Vec<f64> = regression
        .solve(first.delay_s, first.exposure_s)
        .map_or_else(
            || vec![0.0; frames.len()],
            |s| s.residuals.iter().map(|r| r.norm()).collect(),
        );
    let mut sorted = residuals.clone();
    sorted.sort_by(f64::total_cmp);
    let robust_sigma = 1.4826 * sorted[sorted.len() / 2];
    let kept: Vec<TimingFrame> = frames
        .iter()
        .zip(&residuals)
        .filter(|(_, &r)| r.is_finite() && r <= 6.0 * robust_sigma.max(1e-6))
        .map(|(f, _)| *f)
        .collect();
    let trimmed = if kept.len() < frames.len() {
        Regression::new(&kept, &integrals)
    } else {
        None
    };
    let (regression, found) = match trimmed {
        Some(r) => {
            let again = search_timing(&r, search);
            (r, again)
        }
        None => (regression, first),
    };
    let left_out = frames.len() - regression.frames.len();
    let Found {
        delay_s,
        delay_interval_s,
        exposure_s,
        exposure_interval_s,
        exposure_refused,
    } = found;
    // (A NaN interval, from a response no (d, e) fits, is refused too.)
    let width = delay_interval_s[1] - delay_interval_s[0];
    if !width.is_finite() || width > search.delay_tolerance_s {
        return Err(TimingError::DelayNotDetermined {
            best_s: delay_s,
            interval_s: delay_interval_s,
            tolerance_s: search.delay_tolerance_s,
        });
    }
    let best = regression
        .solve(delay_s, exposure_s)
        .ok_or(TimingError::NoExcitation)?;
    let n = (2 * regression.frames.len()) as f64;
    Ok(TimingFit {
        delay_s,
        delay_interval_s,
        exposure_s,
        exposure_interval_s,
        exposure_refused,
        gain: 0.5 * (best.gain[(0, 0)] + best.gain[(1, 1)]),
        drift_um_s: best.drift_um_s,
        rms_residual_um: (best.ssr / n).sqrt(),
        rms_residual_told_um: told.map(|(d, e)| (regression.ssr(d, e) / n).sqrt()),
        frames: regression.frames.len(),
        left_out,
    })
}

/// What the search found (before the delay's tolerance is checked).
struct Found {
    delay_s: f64,
    delay_interval_s: [f64; 2],
    exposure_s: f64,
    exposure_interval_s: [f64; 2],
    exposure_refused: Option<String>,
}

/// The grid search and its refinement (module doc).
fn search_timing(regression: &Regression, search: &TimingSearch) -> Found {
    let ssr = |d: f64, e: f64| regression.ssr(d, e);
    let steps = |max: f64| (max.max(0.0) / GRID_S).round() as usize;
    let delays: Vec<f64> = (0..=steps(search.max_delay_s))
        .map(|k| k as f64 * GRID_S)
        .collect();
    let exposures: Vec<f64> = (0..=steps(search.max_exposure_s))
        .map(|k| k as f64 * GRID_S)
        .collect();
    let table: Vec<Vec<f64>> = delays
        .iter()
        .map(|&d| exposures.iter().map(|&e| ssr(d, e)).collect())
        .collect();
    let (mut bi, mut bj) = (0, 0);
    for (i, row) in table.iter().enumerate() {
        for (j, &v) in row.iter().enumerate() {
            if v < table[bi][bj] {
                (bi, bj) = (i, j);
            }
        }
    }
    let sigma2 = table[bi][bj] / regression.dof();
    let threshold = 3.84 * sigma2;
    let delay_profile: Vec<f64> = table
        .iter()
        .map(|row| row.iter().copied().fold(f64::INFINITY, f64::min))
        .collect();
    let exposure_profile: Vec<f64> = (0..exposures.len())
        .map(|j| table.iter().map(|row| row[j]).fold(f64::INFINITY, f64::min))
        .collect();
    let exposure_interval_s = interval(&exposures, &exposure_profile, threshold);
    let width = exposure_interval_s[1] - exposure_interval_s[0];
    let (exposure_s, exposure_refused) = if width <= search.exposure_tolerance_s {
        let e0 = exposures[bj];
        let e = golden(
            (e0 - GRID_S).max(0.0),
            (e0 + GRID_S).min(search.max_exposure_s),
            |e| ssr(delays[bi], e),
        );
        (e, None)
    } else {
        (
            search.configured_exposure_s,
            Some(format!(
                "exposure: not determined by this response (95 % interval {:.1}..{:.1} ms, \
                 wider than {:.1} ms: no switch of force fell inside an exposure); kept at the \
                 configured {:.1} ms",
                exposure_interval_s[0] * 1e3,
                exposure_interval_s[1] * 1e3,
                search.exposure_tolerance_s * 1e3,
                search.configured_exposure_s * 1e3
            )),
        )
    };
    // The delay at that exposure: its grid, then refined.
    let at_exposure: Vec<f64> = delays.iter().map(|&d| ssr(d, exposure_s)).collect();
    let k = (0..delays.len())
        .min_by(|&a, &b| at_exposure[a].total_cmp(&at_exposure[b]))
        .unwrap_or(0);
    let delay_s = golden(
        (delays[k] - GRID_S).max(0.0),
        (delays[k] + GRID_S).min(search.max_delay_s),
        |d| ssr(d, exposure_s),
    );
    let delay_interval_s = if exposure_refused.is_some() {
        interval(&delays, &at_exposure, threshold)
    } else {
        interval(&delays, &delay_profile, threshold)
    };
    Found {
        delay_s,
        delay_interval_s,
        exposure_s,
        exposure_interval_s,
        exposure_refused,
    }
}

/// The excitation: per frame, the unit direction of the force to command. `lead` frames of
/// none (the bead settles and the fit sees the start), then doublets — `hold` frames one way
/// along a random axis, as many the other — of random sign, so the bead comes back to where
/// it started after each (it never walks out of the view), then `lead` frames of none. The
/// doublets' lengths vary between `hold` and `2 hold` frames so their switches do not beat
/// with anything periodic. Deterministic in `seed` (xorshift64).
pub fn excitation_pattern(frames: usize, lead: usize, hold: usize, seed: u64) -> Vec<Vector2<f64>> {
    let hold = hold.max(1);
    let mut state = seed | 1;
    let mut next = move || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        state
    };
    let mut out = vec![Vector2::zeros(); lead.min(frames)];
    loop {
        let r = next();
        let axis = if r & 1 == 0 {
            Vector2::x()
        } else {
            Vector2::y()
        };
        let sign = if r & 2 == 0 { 1.0 } else { -1.0 };
        let len = hold + (r >> 8) as usize % (hold + 1);
        if out.len() + 2 * len + lead > frames {
            break;
        }
        for s in [sign, -sign] {
            for _ in 0..len {
                out.push(axis * s);
            }
        }
    }
    out.resize(frames, Vector2::zeros());
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An independent plant: Euler at 10 us of `tau y' = u(t - d) - y`, `p' = g y + w`, the
    /// measurement the mean of the fine samples over the exposure, plus Gaussian noise.
    fn respond(
        commands: &[TimingCommand],
        frame_times: &[f64],
        (d, e, tau, g): (f64, f64, f64, f64),
        w: Vector2<f64>,
        noise_um: f64,
        seed: u64,
    ) -> Vec<TimingFrame> {
        let h = 1e-5;
        let end = frame_times.last().copied().unwrap_or(0.0);
        let mut t = frame_times[0] - 0.2;
        let (mut y, mut p) = (Vector2::zeros(), Vector2::new(12.0, -7.0));
        let mut trace = Vec::new();
        while t <= end + h {
            let k = commands.partition_point(|c| c.t_s <= t - d);
            let u = if k == 0 {
                Vector2::zeros()
            } else {
                commands[k - 1].u_um_s
            };
            y += (u - y) * (h / tau);
            p += (y * g + w) * h;
            t += h;
            trace.push((t, p));
        }
        let mut state = seed | 1;
        let mut normal = move || {
            let mut u = || {
                state ^= state << 13;
                state ^= state >> 7;
                state ^= state << 17;
                (state >> 11) as f64 / (1u64 << 53) as f64 + 1e-12
            };
            let (a, b) = (u(), u());
            (-2.0 * a.ln()).sqrt() * (std::f64::consts::TAU * b).cos()
        };
        frame_times
            .iter()
            .map(|&tk| {
                let inside: Vec<_> = trace
                    .iter()
                    .filter(|(t, _)| *t <= tk && (*t > tk - e || (e == 0.0 && *t > tk - h)))
                    .map(|x| x.1)
                    .collect();
                let mean = inside.iter().sum::<Vector2<f64>>() / inside.len().max(1) as f64;
                TimingFrame {
                    t_s: tk,
                    z_um: mean + Vector2::new(normal(), normal()) * noise_um,
                }
            })
            .collect()
    }

    fn run(rate: f64, d: f64, e: f64) -> Result<TimingFit, TimingError> {
        let n = (3.0 * rate) as usize;
        let times: Vec<f64> = (0..n).map(|k| k as f64 / rate).collect();
        let pattern = excitation_pattern(n, 6, 2, 11);
        let commands: Vec<TimingCommand> = times
            .iter()
            .zip(&pattern)
            .map(|(&t, u)| TimingCommand {
                t_s: t,
                u_um_s: u * 150.0,
            })
            .collect();
        let frames = respond(
            &commands,
            &times,
            (d, e, 2e-3, 0.8),
            Vector2::new(3.0, -2.0),
            0.05,
            5,
        );
        fit_timing(
            &frames,
            &commands,
            &TimingSearch {
                max_delay_s: 0.1,
                max_exposure_s: 0.02,
                input_lag_s: 2e-3,
                configured_exposure_s: 0.01,
                exposure_tolerance_s: 3e-3,
                delay_tolerance_s: 6e-3,
            },
            Some((0.0, 0.01)),
        )
    }

    #[test]
    fn the_closed_form_integrals_match_a_fine_integration() {
        let commands = [
            TimingCommand {
                t_s: 0.0,
                u_um_s: Vector2::new(100.0, 0.0),
            },
            TimingCommand {
                t_s: 0.03,
                u_um_s: Vector2::new(-50.0, 20.0),
            },
        ];
        let tau = 4e-3;
        let integrals = Integrals::new(&commands, tau);
        let (mut y, mut x, mut w) = (Vector2::<f64>::zeros(), Vector2::zeros(), Vector2::zeros());
        let h = 1e-6;
        let mut t = 0.0;
        while t < 0.05 {
            let u = if t < 0.03 {
                commands[0].u_um_s
            } else {
                commands[1].u_um_s
            };
            y += (u - y) * (h / tau);
            x += y * h;
            w += x * h;
            t += h;
        }
        let (cx, cw) = integrals.at(0.05);
        assert!((cx - x).norm() < 1e-3 * x.norm(), "{cx} {x}");
        assert!((cw - w).norm() < 1e-3 * w.norm(), "{cw} {w}");
    }

    #[test]
    fn the_delay_is_found_within_a_millisecond_where_the_exposure_cannot_be_told() {
        // 30 Hz, one frame plus 5 ms, 10 ms exposure (the harder twin): every switch falls
        // between exposures, so the exposure is refused and kept as configured (10 ms, right).
        let fit = run(30.0, 1.0 / 30.0 + 0.005, 0.01).unwrap();
        eprintln!("{fit:?}");
        assert!((fit.delay_s - (1.0 / 30.0 + 0.005)).abs() < 1e-3, "{fit:?}");
        assert!(
            fit.exposure_refused
                .as_deref()
                .unwrap()
                .starts_with("exposure:"),
            "{fit:?}"
        );
        assert!((fit.gain - 0.8).abs() < 0.02, "{fit:?}");
        assert!(
            fit.rms_residual_um < fit.rms_residual_told_um.unwrap(),
            "{fit:?}"
        );
    }

    #[test]
    fn a_switch_inside_the_exposure_tells_the_exposure_too() {
        // 100 Hz, 7 ms delay, 6 ms exposure: each switch at t + 7 ms falls in the next frame's
        // exposure [t + 4, t + 10] ms.
        let fit = run(100.0, 0.007, 0.006).unwrap();
        eprintln!("{fit:?}");
        assert!((fit.delay_s - 0.007).abs() < 1e-3, "{fit:?}");
        assert!(fit.exposure_refused.is_none(), "{fit:?}");
        assert!((fit.exposure_s - 0.006).abs() < 1.5e-3, "{fit:?}");
    }

    #[test]
    fn without_excitation_or_frames_it_refuses_by_name() {
        let frames: Vec<TimingFrame> = (0..30)
            .map(|k| TimingFrame {
                t_s: k as f64 * 0.033,
                z_um: Vector2::zeros(),
            })
            .collect();
        let still = [TimingCommand {
            t_s: 0.0,
            u_um_s: Vector2::zeros(),
        }];
        let search = TimingSearch {
            max_delay_s: 0.1,
            max_exposure_s: 0.02,
            input_lag_s: 0.0,
            configured_exposure_s: 0.0,
            exposure_tolerance_s: 3e-3,
            delay_tolerance_s: 6e-3,
        };
        assert_eq!(
            fit_timing(&frames, &still, &search, None),
            Err(TimingError::NoExcitation)
        );
        assert_eq!(
            fit_timing(&frames[..5], &still, &search, None),
            Err(TimingError::TooFewFrames(5))
        );
    }

    #[test]
    fn the_pattern_comes_back_to_where_it_started() {
        let p = excitation_pattern(90, 6, 2, 3);
        assert_eq!(p.len(), 90);
        let sum: Vector2<f64> = p.iter().sum();
        assert!(sum.norm() < 1e-12, "{sum}");
        assert!(p[..6].iter().all(|u| u.norm() == 0.0));
        assert!(p[84..].iter().all(|u| u.norm() == 0.0));
        assert!(p.iter().any(|u| u.x != 0.0) && p.iter().any(|u| u.y != 0.0));
    }
}
