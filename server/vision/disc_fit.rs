//! The subpixel disc-edge fit: where exactly a dark disc's edge lies, and how well that is
//! known.
//!
//! A bead (or a marker dot) seen in brightfield is a dark disc whose edge is the disc convolved
//! with the optical blur. Near the edge the image is modelled, per pixel centre (u, v), as
//!
//! ```text
//! I(u, v) = P(u, v) (1 - c E(r)),   E(r) = erfc((r - R) / (sqrt 2 s)) / 2,
//! P(u, v) = b0 + bx (u - u_ref) + by (v - v_ref),   r = |(u, v) - (x0, y0)|
//! ```
//!
//! (a multiplicative absorber under a locally planar illumination; s is the edge's Gaussian
//! width: blur and pixel box together). The eight parameters (x0, y0, R, s, c, b0, bx, by) are
//! fitted by Gauss–Newton least squares on the pixels of an annulus around the edge only,
//! `R - (2.5 s + 0.5) <= r <= R + (3 s + 1.5)`: the interior is left out, so a bright lensing
//! centre (which turns a thresholded bead into a ring) does not bias anything, and the
//! annulus's ends sit where the model's derivatives vanish, so which pixels fall inside cannot
//! lock the estimate to the pixel grid. Pixels near other discs (`others`) are left out, so a
//! touching neighbour does not pull the fit; the fit does not need a full annulus.
//!
//! Why a fit and not a grey-weighted centroid: the position information of a large disc lives
//! in its edge. A centroid weights every pixel's noise by its distance from the centre, which
//! for a 21 px radius bead gives about twice the error of the edge fit (a fit reaches the
//! Cramér–Rao bound for this model: about 0.03 px per axis at contrast-to-noise 8).
//!
//! The error estimate is the fit's covariance, sigma^2 (J^T J)^-1 with sigma^2 the residual
//! variance, so it grows honestly with noise, with a partial annulus and with a poor model.
//!
//! Pure: plain Rust on the frame's bytes; imports nothing from tokio, axum, serialport or wgpu.
//!
//! Long on purpose: the Gauss–Newton edge fit and its area-sampled model are
//! one algorithm.

use nalgebra::{SMatrix, SVector, Vector2};

use crate::frame::Frame;

const N: usize = 8;
type Mat8 = SMatrix<f64, N, N>;
type Vec8 = SVector<f64, N>;

const SQRT_2: f64 = std::f64::consts::SQRT_2;
/// 1 / sqrt(2 pi).
const INV_SQRT_2PI: f64 = 0.398_942_280_401_432_7;

/// Where to start a fit, or a disc to keep out of it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DiscSeed {
    /// Centre, pixel frame [px].
    pub centre_px: Vector2<f64>,
    /// Radius [px].
    pub radius_px: f64,
}

/// A fitted disc.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DiscFit {
    /// Centre, pixel frame [px].
    pub centre_px: Vector2<f64>,
    /// Edge radius (where the darkening is half its full value) [px].
    pub radius_px: f64,
    /// Gaussian width of the edge (blur and pixel box) [px].
    pub edge_sigma_px: f64,
    /// Fractional darkening of the body (0..1).
    pub contrast: f64,
    /// Background brightness at the centre [DN].
    pub background_dn: f64,
    /// Background gradient along u and v [DN/px].
    pub background_slope_dn_per_px: [f64; 2],
    /// Standard error of each centre coordinate [px], from the covariance.
    pub err_px: f64,
    /// Pixels the fit used.
    pub pixels: usize,
    /// Root-mean-square residual [DN].
    pub residual_rms_dn: f64,
    pub iterations: u32,
}

#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum DiscFitError {
    #[error("only {pixels} pixels of the edge are usable (needs {min})")]
    TooFewPixels { pixels: usize, min: usize },
    #[error("the fit is singular (no edge structure)")]
    Singular,
    #[error("not a dark disc: radius {radius_px:.2} px, edge width {edge_sigma_px:.2} px, contrast {contrast:.3}")]
    NotADisc {
        radius_px: f64,
        edge_sigma_px: f64,
        contrast: f64,
    },
    #[error("the fit did not converge in {iterations} iterations")]
    NoConvergence { iterations: u32 },
}

/// Fewest annulus pixels a fit accepts.
const MIN_PIXELS: usize = 40;
const MAX_ITERATIONS: u32 = 20;

/// Pixels folded into the sums together.
const LANES: usize = 4;

/// Up to [`LANES`] pixels' Jacobian rows and residuals, structure of arrays.
#[derive(Default)]
struct Lanes {
    j: [[f64; LANES]; N],
    residual: [f64; LANES],
    n: usize,
}

/// Per-lane partial sums of J^T J (upper triangle, row by row), J^T r and r^T r.
struct Accumulator {
    upper: [[f64; LANES]; N * (N + 1) / 2],
    jtr: [[f64; LANES]; N],
    rss: [f64; LANES],
    n: usize,
}

impl Default for Accumulator {
    fn default() -> Self {
        Accumulator {
            upper: [[0.0; LANES]; N * (N + 1) / 2],
            jtr: [[0.0; LANES]; N],
            rss: [0.0; LANES],
            n: 0,
        }
    }
}

impl Accumulator {
    #[inline]
    fn fold(&mut self, lanes: &Lanes) {
        let mut idx = 0;
        for a in 0..N {
            for b in a..N {
                for l in 0..LANES {
                    self.upper[idx][l] += lanes.j[a][l] * lanes.j[b][l];
                }
                idx += 1;
            }
            for l in 0..LANES {
                self.jtr[a][l] += lanes.j[a][l] * lanes.residual[l];
            }
        }
        for l in 0..LANES {
            self.rss[l] += lanes.residual[l] * lanes.residual[l];
        }
        self.n += lanes.n;
    }
}

/// Sums of one pass over the annulus at fixed parameters.
struct Pass {
    jtj: Mat8,
    jtr: Vec8,
    rss: f64,
    n: usize,
}

/// Parameters: x0, y0, R, s, c, b0, bx, by.
#[derive(Clone, Copy)]
struct Params([f64; N]);

/// The pixels a fit uses: the annulus around the edge of the disc `(centre, radius)` with
/// edge width `s`, minus the pixels near other discs. Kept fixed while the estimate moves by
/// less than [`BAND_SLACK_PX`], so each Gauss–Newton step sees the same objective.
#[derive(Clone, Copy)]
struct Band {
    centre: Vector2<f64>,
    rmin: f64,
    rmax: f64,
    /// Keep-out margin around other discs [px].
    outer: f64,
    radius: f64,
    s: f64,
}

/// The annulus: from `INNER_SIGMAS s + INNER_PX` inside the edge to `OUTER_SIGMAS s +
/// OUTER_PX` outside it. At 2.5 s the edge's derivative is 4 % of its peak: the pixels
/// beyond carry almost no position information.
const INNER_SIGMAS: f64 = 2.5;
const INNER_PX: f64 = 0.5;
const OUTER_SIGMAS: f64 = 3.0;
const OUTER_PX: f64 = 1.5;

/// How far the estimate may move before the pixel set is chosen again [px].
const BAND_SLACK_PX: f64 = 0.5;

impl Band {
    fn of(p: &Params) -> Band {
        let [x0, y0, radius, s, ..] = p.0;
        let (inner, outer) = (INNER_SIGMAS * s + INNER_PX, OUTER_SIGMAS * s + OUTER_PX);
        Band {
            centre: Vector2::new(x0, y0),
            rmin: (radius - inner).max(0.0),
            rmax: radius + outer,
            outer,
            radius,
            s,
        }
    }

    fn still_fits(&self, p: &Params) -> bool {
        (Vector2::new(p.0[0], p.0[1]) - self.centre).norm() <= BAND_SLACK_PX
            && (p.0[2] - self.radius).abs() <= BAND_SLACK_PX
            && (p.0[3] - self.s).abs() <= 0.3
    }
}

/// The edge profile tabulated: `E = erfc(z) / 2` and `exp(-z^2)` for z in [-Z_MAX, Z_MAX],
/// linearly interpolated (error about 1e-5 of the contrast, far below the 8-bit quantisation)
/// — a third of the cost of evaluating them per pixel.
struct EdgeTable {
    values: Vec<(f64, f64)>,
}

const Z_MAX: f64 = 6.0;
const Z_STEPS_PER_UNIT: f64 = 128.0;

impl EdgeTable {
    fn get() -> &'static EdgeTable {
        static TABLE: std::sync::OnceLock<EdgeTable> = std::sync::OnceLock::new();
        TABLE.get_or_init(|| {
            let n = (2.0 * Z_MAX * Z_STEPS_PER_UNIT) as usize + 2;
            let values = (0..n)
                .map(|i| {
                    let z = i as f64 / Z_STEPS_PER_UNIT - Z_MAX;
                    let (erfc, g) = erfc_and_gauss(z);
                    (0.5 * erfc, g)
                })
                .collect();
            EdgeTable { values }
        })
    }

    /// (E(z), exp(-z^2)).
    #[inline]
    fn at(&self, z: f64) -> (f64, f64) {
        let x = (z.clamp(-Z_MAX, Z_MAX) + Z_MAX) * Z_STEPS_PER_UNIT;
        let i = x as usize;
        let a = x - i as f64;
        match (self.values.get(i), self.values.get(i + 1)) {
            (Some(&(e0, g0)), Some(&(e1, g1))) => (e0 + a * (e1 - e0), g0 + a * (g1 - g0)),
            (Some(&v), None) => v,
            _ => (0.0, 0.0),
        }
    }
}

/// Complementary error function, Abramowitz & Stegun 7.1.26, returned with exp(-x^2) so the
/// caller can reuse it for the Gaussian.
#[inline]
fn erfc_and_gauss(x: f64) -> (f64, f64) {
    let z = x.abs();
    let t = 1.0 / (1.0 + 0.327_591_1 * z);
    let poly = t
        * (0.254_829_592
            + t * (-0.284_496_736
                + t * (1.421_413_741 + t * (-1.453_152_027 + t * 1.061_405_429))));
    let g = (-z * z).exp();
    let tail = poly * g;
    (if x >= 0.0 { tail } else { 2.0 - tail }, g)
}

fn excluded(u: f64, v: f64, others: &[DiscSeed], outer_px: f64) -> bool {
    others.iter().any(|o| {
        let (dx, dy) = (u - o.centre_px.x, v - o.centre_px.y);
        let r = o.radius_px + outer_px;
        dx * dx + dy * dy < r * r
    })
}

/// Fit the disc near `seed` in `frame`, leaving out pixels near `others`.
///
/// The seed should be within about 2 px of the centre and 30 % of the radius; the fit moves
/// the centre at most 1.5 px per iteration.
pub fn fit_disc(
    frame: &Frame,
    seed: &DiscSeed,
    others: &[DiscSeed],
) -> Result<DiscFit, DiscFitError> {
    fit_disc_from(frame, seed, None, others)
}

/// [`fit_disc`] starting from the edge shape of an earlier fit of the same disc (radius, edge
/// width, contrast, background plane), only the centre taken from `seed`: a tracked bead
/// changes little between frames, so the fit converges in about two passes instead of four.
pub fn fit_disc_from(
    frame: &Frame,
    seed: &DiscSeed,
    shape: Option<&DiscFit>,
    others: &[DiscSeed],
) -> Result<DiscFit, DiscFitError> {
    let (w, h) = (frame.width as usize, frame.height as usize);
    if frame.data.len() != w * h || !(seed.radius_px.is_finite() && seed.radius_px > 1.0) {
        return Err(DiscFitError::TooFewPixels {
            pixels: 0,
            min: MIN_PIXELS,
        });
    }
    if !(seed.centre_px.x.is_finite() && seed.centre_px.y.is_finite()) {
        return Err(DiscFitError::Singular);
    }
    let reference = seed.centre_px;
    let mut p = match shape {
        Some(f) if f.radius_px.is_finite() && (f.radius_px / seed.radius_px - 1.0).abs() < 0.25 => {
            let [su, sv] = f.background_slope_dn_per_px;
            let d = seed.centre_px - f.centre_px;
            Params([
                seed.centre_px.x,
                seed.centre_px.y,
                f.radius_px,
                f.edge_sigma_px,
                f.contrast,
                f.background_dn + su * d.x + sv * d.y,
                su,
                sv,
            ])
        }
        _ => initial_params(frame, seed, others)?,
    };
    let mut band = Band::of(&p);
    let mut previous: Option<(Params, f64, Vec8)> = None;
    let mut iterations = 0;
    loop {
        if !band.still_fits(&p) {
            band = Band::of(&p);
            previous = None;
        }
        let pass = accumulate(frame, &p, &band, reference, others);
        if pass.n < MIN_PIXELS {
            return Err(DiscFitError::TooFewPixels {
                pixels: pass.n,
                min: MIN_PIXELS,
            });
        }
        // Backtrack when a step made things worse (same pixel set, so the sums compare).
        if let Some((prev, prev_rss, step)) = previous {
            if pass.rss > prev_rss * (1.0 + 1e-9) && iterations < MAX_ITERATIONS {
                let half = step * 0.5;
                if half.fixed_rows::<3>(0).amax() > 1e-5 {
                    p = apply_step(prev, &half, seed);
                    previous = Some((prev, prev_rss, half));
                    iterations += 1;
                    continue;
                }
            }
        }
        let step = solve(&pass)?;
        // Converged once the step is below the noise floor (1e-2 px against >= 0.01 px RMSE
        // at contrast-to-noise 24). The step is still taken; Gauss-Newton shrinks the error
        // by about ten each pass, so what remains is of order 1e-3 px.
        let converged = step[0].abs() < 1e-2
            && step[1].abs() < 1e-2
            && step[2].abs() < 1e-1
            && step[3].abs() < 1e-1
            && step[4].abs() < 1e-2;
        if converged || iterations >= MAX_ITERATIONS {
            if !converged && step.fixed_rows::<2>(0).amax() > 0.05 {
                return Err(DiscFitError::NoConvergence { iterations });
            }
            let q = if converged {
                apply_step(p, &step, seed)
            } else {
                p
            };
            return finish(&q, &pass, reference, iterations);
        }
        previous = Some((p, pass.rss, step));
        p = apply_step(p, &step, seed);
        iterations += 1;
    }
}

/// Starting values: the seed's geometry, an edge width of 1 px, and background and body levels
/// measured just outside and just inside the seed's edge.
fn initial_params(
    frame: &Frame,
    seed: &DiscSeed,
    others: &[DiscSeed],
) -> Result<Params, DiscFitError> {
    let (w, h) = (frame.width as i64, frame.height as i64);
    let (cx, cy, r) = (seed.centre_px.x, seed.centre_px.y, seed.radius_px);
    let reach = r + 6.0;
    let (mut bg, mut nbg, mut body, mut nbody) = (0.0, 0usize, 0.0, 0usize);
    let u0 = ((cx - reach).floor() as i64).clamp(0, w);
    let u1 = ((cx + reach).ceil() as i64).clamp(0, w);
    let v0 = ((cy - reach).floor() as i64).clamp(0, h);
    let v1 = ((cy + reach).ceil() as i64).clamp(0, h);
    let body_in = (r - 5.0).max(0.5 * r);
    let body_out = (r - 2.0).max(0.5 * r);
    for v in v0..v1 {
        let row = (v * w) as usize;
        let vc = v as f64 + 0.5;
        for u in u0..u1 {
            let uc = u as f64 + 0.5;
            let d = ((uc - cx).powi(2) + (vc - cy).powi(2)).sqrt();
            let level = frame.data[row + u as usize] as f64;
            if d >= r + 3.0 && d <= reach {
                if !excluded(uc, vc, others, 3.0) {
                    bg += level;
                    nbg += 1;
                }
            } else if d >= body_in && d <= body_out && !excluded(uc, vc, others, 3.0) {
                body += level;
                nbody += 1;
            }
        }
    }
    if nbg < 8 || nbody < 4 {
        return Err(DiscFitError::TooFewPixels {
            pixels: nbg.min(nbody),
            min: MIN_PIXELS,
        });
    }
    let (bg, body) = (bg / nbg as f64, body / nbody as f64);
    if bg <= 1.0 {
        return Err(DiscFitError::NotADisc {
            radius_px: r,
            edge_sigma_px: 1.0,
            contrast: 0.0,
        });
    }
    let c = (1.0 - body / bg).clamp(0.05, 0.95);
    Ok(Params([cx, cy, r, 1.0, c, bg, 0.0, 0.0]))
}

/// One pass over the annulus: J^T J, J^T r and the residual sum of squares.
fn accumulate(
    frame: &Frame,
    p: &Params,
    band: &Band,
    reference: Vector2<f64>,
    others: &[DiscSeed],
) -> Pass {
    let [x0, y0, radius, s, c, b0, bx, by] = p.0;
    let (w, h) = (frame.width as i64, frame.height as i64);
    let (bx0, by0, rmin, rmax, outer) = (
        band.centre.x,
        band.centre.y,
        band.rmin,
        band.rmax,
        band.outer,
    );
    let (rmin2, rmax2) = (rmin * rmin, rmax * rmax);
    let inv_s = 1.0 / s;
    let inv_sqrt2_s = inv_s / SQRT_2;
    let phi_scale = INV_SQRT_2PI * inv_s;
    let u0 = ((bx0 - rmax).floor() as i64).clamp(0, w);
    let u1 = ((bx0 + rmax).ceil() as i64 + 1).clamp(0, w);
    let v0 = ((by0 - rmax).floor() as i64).clamp(0, h);
    let v1 = ((by0 + rmax).ceil() as i64 + 1).clamp(0, h);
    // Only the others that can reach the annulus.
    let near: Vec<DiscSeed> = others
        .iter()
        .filter(|o| (o.centre_px - band.centre).norm() < rmax + o.radius_px + outer)
        .copied()
        .collect();
    // J rows are gathered four pixels at a time (structure of arrays) and folded into J^T J
    // lane by lane: the compiler turns the lanes into packed SIMD operations.
    let mut acc = Accumulator::default();
    let mut lanes = Lanes::default();
    let table = EdgeTable::get();
    let data = &frame.data;
    for v in v0..v1 {
        let vc = v as f64 + 0.5;
        let band_dy2 = (vc - by0) * (vc - by0);
        if band_dy2 > rmax2 {
            continue;
        }
        let dy = vc - y0;
        let row = (v * w) as usize;
        let pv = vc - reference.y;
        // The row's pixels in the annulus: one span, or two around the inner hole.
        let half_out = (rmax2 - band_dy2).sqrt();
        let half_in = if band_dy2 < rmin2 {
            (rmin2 - band_dy2).sqrt()
        } else {
            0.0
        };
        let span = |a: f64, b: f64| -> (i64, i64) {
            (
                ((a - 0.5).ceil() as i64).clamp(u0, u1),
                (((b - 0.5).floor() as i64) + 1).clamp(u0, u1),
            )
        };
        let spans = if half_in > 0.0 {
            [
                span(bx0 - half_out, bx0 - half_in),
                span(bx0 + half_in, bx0 + half_out),
            ]
        } else {
            [span(bx0 - half_out, bx0 + half_out), (0, 0)]
        };
        for (start, stop) in spans {
            if stop <= start {
                continue;
            }
            let Some(pixels) = data.get(row + start as usize..row + stop as usize) else {
                continue;
            };
            for (i, &level) in pixels.iter().enumerate() {
                let uc = (start + i as i64) as f64 + 0.5;
                if !near.is_empty() && excluded(uc, vc, &near, outer) {
                    continue;
                }
                let dx = uc - x0;
                let r = (dx * dx + dy * dy).sqrt().max(1e-9);
                let (e, g) = table.at((r - radius) * inv_sqrt2_s);
                let phi = phi_scale * g;
                let pu = uc - reference.x;
                let plane = b0 + bx * pu + by * pv;
                let t = 1.0 - c * e;
                let k = -plane * c * phi;
                let inv_r = 1.0 / r;
                let l = lanes.n;
                lanes.j[0][l] = k * dx * inv_r;
                lanes.j[1][l] = k * dy * inv_r;
                lanes.j[2][l] = k;
                lanes.j[3][l] = k * (r - radius) * inv_s;
                lanes.j[4][l] = -plane * e;
                lanes.j[5][l] = t;
                lanes.j[6][l] = pu * t;
                lanes.j[7][l] = pv * t;
                lanes.residual[l] = level as f64 - plane * t;
                lanes.n += 1;
                if lanes.n == LANES {
                    acc.fold(&lanes);
                    lanes = Lanes::default();
                }
            }
        }
    }
    if lanes.n > 0 {
        // Unused lanes are zero: they add nothing.
        acc.fold(&lanes);
    }
    let (upper, jtr, rss, n) = (acc.upper, acc.jtr, acc.rss, acc.n);
    let sum = |lanes: &[f64; LANES]| lanes.iter().sum::<f64>();
    let mut jtj = Mat8::zeros();
    let mut idx = 0;
    for a in 0..N {
        for b in a..N {
            let v = sum(&upper[idx]);
            jtj[(a, b)] = v;
            jtj[(b, a)] = v;
            idx += 1;
        }
    }
    let jtr = Vec8::from_fn(|a, _| sum(&jtr[a]));
    let rss = sum(&rss);
    Pass { jtj, jtr, rss, n }
}

/// The Gauss–Newton step, lightly damped (Levenberg) for robustness.
fn solve(pass: &Pass) -> Result<Vec8, DiscFitError> {
    let mut a = pass.jtj;
    for k in 0..N {
        a[(k, k)] *= 1.0 + 1e-6;
    }
    let chol = a.cholesky().ok_or(DiscFitError::Singular)?;
    let step = chol.solve(&pass.jtr);
    if step.iter().all(|x| x.is_finite()) {
        Ok(step)
    } else {
        Err(DiscFitError::Singular)
    }
}

fn apply_step(p: Params, step: &Vec8, seed: &DiscSeed) -> Params {
    let mut q = p.0;
    for k in 0..N {
        let mut d = step[k];
        if k < 3 {
            d = d.clamp(-1.5, 1.5);
        }
        q[k] += d;
    }
    let r_max = (seed.radius_px * 3.0).max(4.0);
    q[2] = q[2].clamp(1.0, r_max);
    q[3] = q[3].clamp(0.3, (0.3 * q[2]).max(0.35));
    q[4] = q[4].clamp(0.005, 1.5);
    q[5] = q[5].max(1.0);
    Params(q)
}

fn finish(
    p: &Params,
    pass: &Pass,
    reference: Vector2<f64>,
    iterations: u32,
) -> Result<DiscFit, DiscFitError> {
    let [x0, y0, radius, s, c, b0, bx, by] = p.0;
    if !(c > 0.02 && s < 0.3 * radius && radius > 1.0) {
        return Err(DiscFitError::NotADisc {
            radius_px: radius,
            edge_sigma_px: s,
            contrast: c,
        });
    }
    let dof = pass.n.saturating_sub(N).max(1) as f64;
    let sigma2 = pass.rss / dof;
    let cov = pass.jtj.try_inverse().ok_or(DiscFitError::Singular)? * sigma2;
    let var = 0.5 * (cov[(0, 0)] + cov[(1, 1)]);
    if !(var.is_finite() && var >= 0.0) {
        return Err(DiscFitError::Singular);
    }
    // The darkening must stand out of the noise: contrast at least 8 standard errors.
    if c.is_nan() || c <= 8.0 * cov[(4, 4)].max(0.0).sqrt() {
        return Err(DiscFitError::NotADisc {
            radius_px: radius,
            edge_sigma_px: s,
            contrast: c,
        });
    }
    Ok(DiscFit {
        centre_px: Vector2::new(x0, y0),
        radius_px: radius,
        edge_sigma_px: s,
        contrast: c,
        background_dn: b0 + bx * (x0 - reference.x) + by * (y0 - reference.y),
        background_slope_dn_per_px: [bx, by],
        err_px: var.sqrt(),
        pixels: pass.n,
        residual_rms_dn: (pass.rss / pass.n as f64).sqrt(),
        iterations,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A clean synthetic disc drawn with the model itself.
    fn disc_frame(cx: f64, cy: f64, r: f64) -> Frame {
        let (w, h) = (96u32, 96u32);
        let mut data = Vec::with_capacity((w * h) as usize);
        for v in 0..h {
            for u in 0..w {
                let d = ((u as f64 + 0.5 - cx).powi(2) + (v as f64 + 0.5 - cy).powi(2)).sqrt();
                let e = 0.5 * erfc_and_gauss((d - r) / (SQRT_2 * 0.95)).0;
                data.push((180.0 * (1.0 - 0.5 * e) + 0.5) as u8);
            }
        }
        Frame {
            width: w,
            height: h,
            data,
            seq: 0,
            timestamp_s: 0.0,
        }
    }

    #[test]
    fn recovers_a_clean_disc_from_an_offset_seed() {
        let frame = disc_frame(47.37, 50.81, 20.0);
        let seed = DiscSeed {
            centre_px: Vector2::new(46.0, 52.0),
            radius_px: 18.0,
        };
        let fit = fit_disc(&frame, &seed, &[]).unwrap();
        assert!(
            (fit.centre_px - Vector2::new(47.37, 50.81)).norm() < 0.01,
            "{fit:?}"
        );
        assert!((fit.radius_px - 20.0).abs() < 0.05, "{fit:?}");
    }

    #[test]
    fn a_warm_start_gives_the_same_answer_in_fewer_passes() {
        let frame = disc_frame(47.37, 50.81, 20.0);
        let seed = DiscSeed {
            centre_px: Vector2::new(46.9, 51.2),
            radius_px: 19.0,
        };
        let cold = fit_disc(&frame, &seed, &[]).unwrap();
        let moved = disc_frame(48.02, 50.11, 20.0);
        let seed = DiscSeed {
            centre_px: Vector2::new(48.3, 49.8),
            radius_px: 20.0,
        };
        let warm = fit_disc_from(&moved, &seed, Some(&cold), &[]).unwrap();
        assert!(
            (warm.centre_px - Vector2::new(48.02, 50.11)).norm() < 0.01,
            "{warm:?}"
        );
        assert!(
            warm.iterations < cold.iterations,
            "{} vs {}",
            warm.iterations,
            cold.iterations
        );
    }

    #[test]
    fn a_flat_frame_is_not_a_disc() {
        let frame = Frame::filled(96, 96, 150);
        let seed = DiscSeed {
            centre_px: Vector2::new(48.0, 48.0),
            radius_px: 15.0,
        };
        let fit = fit_disc(&frame, &seed, &[]);
        assert!(fit.is_err(), "{fit:?}");
    }

    #[test]
    fn malformed_input_is_refused_not_panicking() {
        let mut frame = Frame::filled(32, 32, 100);
        frame.data.truncate(10);
        let seed = DiscSeed {
            centre_px: Vector2::new(16.0, 16.0),
            radius_px: 8.0,
        };
        assert!(fit_disc(&frame, &seed, &[]).is_err());
        let frame = Frame::filled(32, 32, 100);
        let nan = DiscSeed {
            centre_px: Vector2::new(f64::NAN, 16.0),
            radius_px: 8.0,
        };
        assert!(fit_disc(&frame, &nan, &[]).is_err());
        let outside = DiscSeed {
            centre_px: Vector2::new(-500.0, 16.0),
            radius_px: 8.0,
        };
        assert!(fit_disc(&frame, &outside, &[]).is_err());
    }
}
