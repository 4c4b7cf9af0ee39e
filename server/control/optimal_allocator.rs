//! The default allocator: the least current that delivers the requested force, within the
//! limits, and continuous in time.
//!
//! Why the thesis's solver was unstable, and what this one does about it (PHYSICS.md):
//!
//! - F(I) = F(-I) and, with four currents for two force components, every request has a 2-D
//!   family of solutions. An unregularised solver wanders across it. Here the objective is the
//!   least current (equal coils: least power), `1/2 |I|^2 + w/2 |I - I_prev|^2`, so the answer is
//!   a definite point; the small `w` term and a sign alignment with the previous answer keep it
//!   on one branch from tick to tick.
//! - At I = 0 the Jacobian of F is zero, so a solver started there cannot move. Here a cold
//!   start seeds from the largest-force solution in the requested direction, scaled down: since
//!   F(sI) = s^2 F(I), `sqrt(r / r_max) I_max` delivers exactly the request and is a feasible start.
//!
//! Both problems are solved in scaled units (currents over the limit, forces over a reference):
//!
//! - **least current** for a force f: Newton's method on the KKT conditions with an active set
//!   for the current limits: free coils satisfy (1 + w) x - w x_prev - 2 sum_k l_k Q_k x = 0 and
//!   F(x) = f; coils at a limit stay there while their multiplier has the right sign. Newton
//!   steps are Gauss–Newton steps with a tiny Levenberg damping, so the symmetric points of the
//!   rig (where a multiplier is undetermined) do not break the solve.
//! - **largest force along u**: exact, by enumerating the faces of the current box
//!   ([`max_force_exact`]): closed form on the edges, the real roots of a quartic or sextic in
//!   the Lagrange multiplier on the 2- and 3-dimensional faces. No start point, so no local
//!   maximum: the answer is the same warm or cold (the previous answer only breaks exact ties).

use nalgebra::{Matrix4, SMatrix, SVector, Vector2, Vector4};

use super::allocator::{Allocation, Allocator};
use super::force_map::ForceMap;
use crate::physics::Currents;

/// Tolerances and weights of the optimal allocator.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OptimalAllocator {
    /// Weight of staying near the previous currents against using least current
    /// (dimensionless). Default 0.05.
    pub smoothing: f64,
    previous: Option<Vector4<f64>>,
    previous_max: Option<Vector4<f64>>,
}

impl Default for OptimalAllocator {
    fn default() -> Self {
        OptimalAllocator {
            smoothing: 0.05,
            previous: None,
            previous_max: None,
        }
    }
}

/// The problem in scaled units: x = I / I_max, forces over `force_scale`.
struct Scaled {
    q: [Matrix4<f64>; 2],
    limit_a: f64,
    force_scale: f64,
}

impl Scaled {
    fn new(map: &ForceMap) -> Scaled {
        let l2 = map.limit_a * map.limit_a;
        let force_scale = ((map.q[0].norm() + map.q[1].norm()) * l2).max(f64::MIN_POSITIVE);
        Scaled {
            q: [map.q[0] * (l2 / force_scale), map.q[1] * (l2 / force_scale)],
            limit_a: map.limit_a,
            force_scale,
        }
    }

    fn force(&self, x: &Vector4<f64>) -> Vector2<f64> {
        Vector2::new(x.dot(&(self.q[0] * x)), x.dot(&(self.q[1] * x)))
    }

    fn currents(&self, x: &Vector4<f64>) -> Currents {
        // Rounding may leave a limit-pinned coil a hair beyond 1.
        Currents(std::array::from_fn(|i| {
            x[i].clamp(-1.0, 1.0) * self.limit_a
        }))
    }
}

const CONVERGED: f64 = 1e-11;
const BOX_SLACK: f64 = 1e-9;
const MAX_NEWTON: usize = 40;
const MAX_ACTIVE_SET_CHANGES: usize = 10;

/// One damped Gauss–Newton solve of R(z) = 0 from `z`; `None` if it does not converge.
fn newton<const N: usize>(
    mut z: SVector<f64, N>,
    system: impl Fn(&SVector<f64, N>) -> (SVector<f64, N>, SMatrix<f64, N, N>),
) -> Option<SVector<f64, N>> {
    let (mut r, mut j) = system(&z);
    for _ in 0..MAX_NEWTON {
        let norm = r.amax();
        if norm < CONVERGED {
            return Some(z);
        }
        let jt = j.transpose();
        let mut normal = jt * j;
        let damping = 1e-14 * normal.diagonal().amax().max(1e-300);
        for k in 0..N {
            normal[(k, k)] += damping;
        }
        let step = normal.cholesky()?.solve(&(-(jt * r)));
        let mut t = 1.0;
        loop {
            let trial = z + step * t;
            let (r_trial, j_trial) = system(&trial);
            if r_trial.norm() < (1.0 - 1e-4 * t) * r.norm() {
                z = trial;
                r = r_trial;
                j = j_trial;
                break;
            }
            t *= 0.5;
            if t < 1e-3 {
                // No progress along the Newton direction: converged to rounding, or this start
                // does not lead anywhere.
                return (r.amax() < CONVERGED * 100.0).then_some(z);
            }
        }
        if !z.iter().all(|v| v.is_finite()) {
            return None;
        }
    }
    (r.amax() < CONVERGED * 100.0).then_some(z)
}

/// Which coils sit at a limit: `Some(+1 or -1)`.
type Active = [Option<f64>; 4];

fn active_from(x: &Vector4<f64>) -> Active {
    std::array::from_fn(|i| (x[i].abs() >= 1.0 - BOX_SLACK).then(|| x[i].signum()))
}

/// The most violated limit among free coils, if any.
fn worst_violation(x: &Vector4<f64>, active: &Active) -> Option<usize> {
    (0..4)
        .filter(|&i| active[i].is_none() && x[i].abs() > 1.0 + BOX_SLACK)
        .max_by(|&a, &b| x[a].abs().total_cmp(&x[b].abs()))
}

/// Least current for the scaled force `f`, near `previous`: Newton on the KKT system from `x0`.
/// Unknowns z = (x0..x3, l_x, l_y).
fn least_current_from(
    s: &Scaled,
    f: Vector2<f64>,
    previous: Vector4<f64>,
    w: f64,
    x0: Vector4<f64>,
) -> Option<Vector4<f64>> {
    let mut active = active_from(&x0);
    let x_start = x0.map(|v| v.clamp(-1.0, 1.0));
    // Multipliers: least squares of the stationarity condition at the start.
    let g = x_start * (1.0 + w) - previous * w;
    let a = nalgebra::Matrix4x2::from_columns(&[s.q[0] * x_start * 2.0, s.q[1] * x_start * 2.0]);
    let lambda = (a.transpose() * a)
        .try_inverse()
        .map(|inv| inv * a.transpose() * g)
        .unwrap_or_else(Vector2::zeros);
    let mut z = SVector::<f64, 6>::from_column_slice(&[
        x_start[0], x_start[1], x_start[2], x_start[3], lambda.x, lambda.y,
    ]);
    for _ in 0..MAX_ACTIVE_SET_CHANGES {
        let pinned = active;
        let system = |z: &SVector<f64, 6>| {
            let x = Vector4::new(z[0], z[1], z[2], z[3]);
            let l = Vector2::new(z[4], z[5]);
            let qx = [s.q[0] * x, s.q[1] * x];
            let mut res = SVector::<f64, 6>::zeros();
            let mut jac = SMatrix::<f64, 6, 6>::zeros();
            for i in 0..4 {
                match pinned[i] {
                    Some(sign) => {
                        res[i] = x[i] - sign;
                        jac[(i, i)] = 1.0;
                    }
                    None => {
                        res[i] = (1.0 + w) * x[i]
                            - w * previous[i]
                            - 2.0 * (l.x * qx[0][i] + l.y * qx[1][i]);
                        for c in 0..4 {
                            jac[(i, c)] = -2.0 * (l.x * s.q[0][(i, c)] + l.y * s.q[1][(i, c)]);
                        }
                        jac[(i, i)] += 1.0 + w;
                        jac[(i, 4)] = -2.0 * qx[0][i];
                        jac[(i, 5)] = -2.0 * qx[1][i];
                    }
                }
            }
            for k in 0..2 {
                res[4 + k] = x.dot(&qx[k]) - f[k];
                for c in 0..4 {
                    jac[(4 + k, c)] = 2.0 * qx[k][c];
                }
            }
            (res, jac)
        };
        z = newton(z, system)?;
        let x = Vector4::new(z[0], z[1], z[2], z[3]);
        if let Some(i) = worst_violation(&x, &active) {
            active[i] = Some(x[i].signum());
            z[i] = x[i].signum();
            continue;
        }
        let l = Vector2::new(z[4], z[5]);
        let release = (0..4)
            .filter_map(|i| {
                let sign = active[i]?;
                let g = (1.0 + w) * x[i]
                    - w * previous[i]
                    - 2.0 * (l.x * (s.q[0] * x)[i] + l.y * (s.q[1] * x)[i]);
                (g * sign > 1e-9).then_some((i, g * sign))
            })
            .max_by(|a, b| a.1.total_cmp(&b.1));
        if let Some((i, _)) = release {
            active[i] = None;
            continue;
        }
        return (x.amax() <= 1.0 + BOX_SLACK).then_some(x);
    }
    None
}

// ---------------------------------------------------------------------------------------------
// The largest force along a direction, exactly.

/// A polynomial in the multiplier mu, coefficients from the constant term up, degree <= 6.
#[derive(Clone, Copy, Debug)]
struct Poly {
    c: [f64; 7],
    len: usize,
}

impl Poly {
    const ZERO: Poly = Poly {
        c: [0.0; 7],
        len: 0,
    };

    /// a + b mu.
    fn linear(a: f64, b: f64) -> Poly {
        let mut c = [0.0; 7];
        c[0] = a;
        c[1] = b;
        Poly { c, len: 2 }
    }

    fn eval(&self, x: f64) -> f64 {
        self.c[..self.len]
            .iter()
            .rev()
            .fold(0.0, |acc, &a| acc * x + a)
    }

    fn add(&self, o: &Poly) -> Poly {
        let len = self.len.max(o.len);
        let mut c = [0.0; 7];
        for (k, v) in c.iter_mut().enumerate().take(len) {
            *v = self.c[k] + o.c[k];
        }
        Poly { c, len }
    }

    fn sub(&self, o: &Poly) -> Poly {
        self.add(&o.scale(-1.0))
    }

    fn scale(&self, s: f64) -> Poly {
        let mut p = *self;
        for v in p.c.iter_mut() {
            *v *= s;
        }
        p
    }

    fn mul(&self, o: &Poly) -> Poly {
        if self.len == 0 || o.len == 0 {
            return Poly::ZERO;
        }
        let len = self.len + o.len - 1;
        debug_assert!(len <= 7);
        let mut c = [0.0; 7];
        for i in 0..self.len {
            for j in 0..o.len {
                c[i + j] += self.c[i] * o.c[j];
            }
        }
        Poly { c, len }
    }

    fn derivative(&self) -> Poly {
        let mut c = [0.0; 7];
        for k in 1..self.len {
            c[k - 1] = self.c[k] * k as f64;
        }
        Poly {
            c,
            len: self.len.saturating_sub(1),
        }
    }

    /// Drop leading coefficients that are rounding noise against the largest one.
    fn trimmed(&self) -> Poly {
        let big = self.c[..self.len]
            .iter()
            .fold(0.0f64, |m, v| m.max(v.abs()));
        let mut p = *self;
        while p.len > 0 && p.c[p.len - 1].abs() <= 1e-13 * big {
            p.len -= 1;
        }
        p
    }
}

/// Up to 12 real numbers on the stack (roots, critical points): no heap in the query.
#[derive(Clone, Copy, Debug)]
struct Roots {
    v: [f64; 12],
    n: usize,
}

impl Roots {
    const EMPTY: Roots = Roots { v: [0.0; 12], n: 0 };

    fn push(&mut self, x: f64) {
        // A degree-6 polynomial gives at most 6 bracketed roots and 5 touching ones.
        if self.n < self.v.len() {
            self.v[self.n] = x;
            self.n += 1;
        }
    }

    fn as_slice(&self) -> &[f64] {
        &self.v[..self.n]
    }
}

/// Stopping test of the root polish: the bracket or the step is below an absolute tolerance
/// (roots near 0, where a relative test never stops) plus a relative one (large roots).
/// Multipliers are O(1) in the scaled problem, so 1e-14 absolute is far below what the
/// feasibility test of a candidate (1e-9) can see.
const ROOT_ABS_TOL: f64 = 1e-14;
const ROOT_REL_TOL: f64 = 4.0 * f64::EPSILON;
const ROOT_MAX_STEPS: usize = 60;

/// Real roots of `p` (degree <= 6), each once, to rounding.
///
/// Between two neighbouring real roots of p' the polynomial is monotone, so each such interval
/// (and the two outer ones, bounded by Cauchy's bound 1 + max |a_k / a_n|) holds at most one
/// root, found by Newton's method safeguarded by bisection. Roots of p' where p touches zero
/// without a sign change (double roots) are kept too.
fn real_roots(p: &Poly) -> Roots {
    let p = p.trimmed();
    let mut out = Roots::EMPTY;
    match p.len {
        0 | 1 => {}
        2 => out.push(-p.c[0] / p.c[1]),
        3 => {
            let (a, b, c) = (p.c[2], p.c[1], p.c[0]);
            let disc = b * b - 4.0 * a * c;
            if disc >= 0.0 {
                let q = -0.5 * (b + b.signum() * disc.sqrt());
                if q != 0.0 {
                    out.push(q / a);
                    out.push(c / q);
                } else {
                    out.push(0.0);
                }
            }
        }
        _ => {
            let lead = p.c[p.len - 1];
            let bound = 1.0
                + p.c[..p.len - 1]
                    .iter()
                    .fold(0.0f64, |m, v| m.max((v / lead).abs()));
            let dp = p.derivative();
            let mut critical = Roots::EMPTY;
            for &c in real_roots(&dp).as_slice() {
                if c.abs() < bound {
                    critical.push(c);
                }
            }
            critical.v[..critical.n].sort_unstable_by(f64::total_cmp);
            let critical = critical.as_slice();
            let scale = p.c[..p.len].iter().fold(0.0f64, |m, v| m.max(v.abs()));
            let mut lo = -bound;
            let mut f_lo = p.eval(lo);
            for k in 0..=critical.len() {
                let hi = critical.get(k).copied().unwrap_or(bound);
                let f_hi = p.eval(hi);
                if f_lo == 0.0 {
                    out.push(lo);
                } else if f_lo.signum() != f_hi.signum() && f_hi != 0.0 {
                    out.push(bracketed_newton(&p, &dp, lo, hi, f_lo));
                }
                if k < critical.len() {
                    // A touching (double) root at the critical point.
                    let magnitude = scale * (1.0 + hi.abs()).powi(p.len as i32 - 1);
                    if f_hi == 0.0 || f_hi.abs() <= 1e-14 * magnitude {
                        out.push(hi);
                    }
                }
                lo = hi;
                f_lo = f_hi;
            }
        }
    }
    out
}

/// The root of `p` in [lo, hi], where p changes sign (p(lo) = f_lo).
fn bracketed_newton(p: &Poly, dp: &Poly, mut lo: f64, mut hi: f64, f_lo: f64) -> f64 {
    let rising = f_lo < 0.0;
    let mut x = 0.5 * (lo + hi);
    for _ in 0..ROOT_MAX_STEPS {
        let f = p.eval(x);
        if f == 0.0 {
            return x;
        }
        if (f < 0.0) == rising {
            lo = x;
        } else {
            hi = x;
        }
        let d = dp.eval(x);
        let newton = x - f / d;
        let next = if newton > lo && newton < hi {
            newton
        } else {
            0.5 * (lo + hi)
        };
        let tol = ROOT_ABS_TOL + ROOT_REL_TOL * next.abs();
        if (next - x).abs() <= tol || hi - lo <= tol {
            return next;
        }
        x = next;
    }
    x
}

/// One face of the current box: coils in `free` move, the others sit at `sign` (+1 or -1).
#[derive(Clone, Copy, Debug)]
struct Face {
    free: [usize; 3],
    m: usize,
    sign: [f64; 4],
}

/// Every face of dimension 1 to 3 of the box [-1, 1]^4, one of each mirror pair.
const FACES: [Face; 32] = faces();

/// The faces the largest-force query searches, as the pinned coils' signs (+1 or -1, 0 for a
/// free coil), in the query's order: for other implementations of the same search (the wgpu
/// shader of the authority map).
pub fn box_faces() -> [[f64; 4]; 32] {
    FACES.map(|f| f.sign)
}

const fn faces() -> [Face; 32] {
    let mut out = [Face {
        free: [0; 3],
        m: 0,
        sign: [0.0; 4],
    }; 32];
    let mut n = 0;
    let mut m = 1;
    while m <= 3 {
        let mut mask = 0u32;
        while mask < 16 {
            if mask.count_ones() as usize == m {
                let mut free = [0usize; 3];
                let mut nf = 0;
                let mut pinned = [0usize; 4];
                let mut np = 0;
                let mut i = 0;
                while i < 4 {
                    if mask & (1 << i) != 0 {
                        free[nf] = i;
                        nf += 1;
                    } else {
                        pinned[np] = i;
                        np += 1;
                    }
                    i += 1;
                }
                // The first pinned coil at +1 (its mirror has the same force); the rest either way.
                let mut pattern = 0u32;
                while pattern < (1 << (np - 1)) {
                    let mut sign = [0.0; 4];
                    sign[pinned[0]] = 1.0;
                    let mut k = 1;
                    while k < np {
                        sign[pinned[k]] = if pattern & (1 << (k - 1)) == 0 {
                            1.0
                        } else {
                            -1.0
                        };
                        k += 1;
                    }
                    out[n] = Face { free, m, sign };
                    n += 1;
                    pattern += 1;
                }
            }
            mask += 1;
        }
        m += 1;
    }
    out
}

/// The KKT point of a face as polynomials in mu: the free currents are N(mu) / d(mu), with
/// d = det(M_ff) and N = adj(M_ff) b, for the matrix entries `mat(r, c)` and right side `rhs(r)`
/// (indices into the face's free coils).
fn adjugate_solve(
    m: usize,
    mat: impl Fn(usize, usize) -> Poly,
    rhs: impl Fn(usize) -> Poly,
) -> ([Poly; 3], Poly) {
    let mut n = [Poly::ZERO; 3];
    match m {
        2 => {
            let (m00, m01, m11) = (mat(0, 0), mat(0, 1), mat(1, 1));
            let (b0, b1) = (rhs(0), rhs(1));
            let d = m00.mul(&m11).sub(&m01.mul(&m01));
            n[0] = m11.mul(&b0).sub(&m01.mul(&b1));
            n[1] = m00.mul(&b1).sub(&m01.mul(&b0));
            (n, d)
        }
        _ => {
            let (m00, m01, m02) = (mat(0, 0), mat(0, 1), mat(0, 2));
            let (m11, m12, m22) = (mat(1, 1), mat(1, 2), mat(2, 2));
            // Cofactors of the symmetric matrix (its adjugate is symmetric too).
            let c00 = m11.mul(&m22).sub(&m12.mul(&m12));
            let c01 = m12.mul(&m02).sub(&m01.mul(&m22));
            let c02 = m01.mul(&m12).sub(&m11.mul(&m02));
            let c11 = m00.mul(&m22).sub(&m02.mul(&m02));
            let c12 = m01.mul(&m02).sub(&m00.mul(&m12));
            let c22 = m00.mul(&m11).sub(&m01.mul(&m01));
            let d = m00.mul(&c00).add(&m01.mul(&c01)).add(&m02.mul(&c02));
            let b = [rhs(0), rhs(1), rhs(2)];
            let row = |c0: &Poly, c1: &Poly, c2: &Poly| {
                c0.mul(&b[0]).add(&c1.mul(&b[1])).add(&c2.mul(&b[2]))
            };
            n[0] = row(&c00, &c01, &c02);
            n[1] = row(&c01, &c11, &c12);
            n[2] = row(&c02, &c12, &c22);
            (n, d)
        }
    }
}

/// The best candidate so far, its multiplier, and how to break ties.
struct Best<'a> {
    a: &'a Matrix4<f64>,
    b: &'a Matrix4<f64>,
    prefer: Option<Vector4<f64>>,
    found: Option<(Vector4<f64>, f64)>,
    /// The Lagrange multiplier of the best candidate, if known: A + mu B bounds every face.
    mu: Option<f64>,
}

impl Best<'_> {
    /// Keep `x` if it is in the box, on the ray (x^T B x = 0 to rounding) and gives more force.
    /// Between equal forces, the one nearer the previous answer (either sign) wins.
    fn consider(&mut self, x: Vector4<f64>, mu: Option<f64>) {
        if x.amax().is_nan() || x.amax() > 1.0 + 1e-9 {
            return;
        }
        let x = x.map(|v| v.clamp(-1.0, 1.0));
        let r = x.dot(&(self.a * x));
        let off = x.dot(&(self.b * x));
        if !(r > 0.0 && off.abs() <= 1e-9 * (1.0 + r)) {
            return;
        }
        let better = match self.found {
            None => true,
            Some((xb, rb)) => {
                r > rb * (1.0 + 1e-9)
                    || (r >= rb * (1.0 - 1e-9)
                        && self
                            .prefer
                            .is_some_and(|p| p.dot(&x).abs() > p.dot(&xb).abs()))
            }
        };
        if better {
            self.found = Some((x, r));
            self.mu = mu.filter(|m| m.is_finite());
        }
    }

    /// A face whose bound is below this cannot hold a better answer, nor an exact tie.
    fn prune_below(&self) -> f64 {
        self.found
            .map_or(f64::NEG_INFINITY, |(_, r)| r * (1.0 - 1e-9))
    }
}

/// An upper bound of x^T M x over a face (pinned coils at `face.sign`, free ones in [-1, 1]):
/// s^T M s + 2 sum_f |(M s)_f| + sum_f max(M_ff, 0) + sum_{f != g} |M_fg|, term by term the
/// largest each part of x^T M x = s^T M s + 2 t^T (M s)_f + t^T M_ff t can be for |t_f| <= 1.
fn face_bound(m: &Matrix4<f64>, face: &Face) -> f64 {
    let sign = Vector4::from(face.sign);
    let ms = m * sign;
    let free = &face.free[..face.m];
    let mut bound = sign.dot(&ms);
    for (k, &f) in free.iter().enumerate() {
        bound += 2.0 * ms[f].abs() + m[(f, f)].max(0.0);
        for &g in &free[k + 1..] {
            bound += 2.0 * m[(f, g)].abs();
        }
    }
    bound
}

/// The face of `FACES` that holds `x` (scaled currents) in its relative interior, if any.
fn face_of(x: &Vector4<f64>) -> Option<usize> {
    let pinned: [bool; 4] = std::array::from_fn(|i| x[i].abs() >= 1.0 - 1e-7);
    let first = pinned.iter().position(|&p| p)?;
    let flip = x[first].signum();
    FACES.iter().position(|face| {
        (0..4).all(|i| {
            if pinned[i] {
                face.sign[i] == x[i].signum() * flip
            } else {
                face.sign[i] == 0.0
            }
        })
    })
}

/// Every candidate of one face into `best` (see [`max_force_exact`]).
fn search_face(face: &Face, a: &Matrix4<f64>, b: &Matrix4<f64>, best: &mut Best) {
    let sign = Vector4::from(face.sign);
    let (a_s, b_s) = (a * sign, b * sign);
    let free = &face.free[..face.m];
    if face.m == 1 {
        let f = free[0];
        let (qa, qb, qc) = (b[(f, f)], 2.0 * b_s[f], sign.dot(&b_s));
        let roots = real_roots(&Poly {
            c: [qc, qb, qa, 0.0, 0.0, 0.0, 0.0],
            len: 3,
        });
        for &t in roots.as_slice() {
            let mut x = sign;
            x[f] = t;
            // Stationary on the edge: (A x)_f + mu (B x)_f = 0.
            let (ax, bx) = ((a * x)[f], (b * x)[f]);
            best.consider(x, (bx != 0.0).then(|| -ax / bx));
        }
        return;
    }
    let place = |t: &[f64]| {
        let mut x = sign;
        for (k, &i) in free.iter().enumerate() {
            x[i] = t[k];
        }
        x
    };
    // Lagrange points.
    let (n, d) = adjugate_solve(
        face.m,
        |r, c| Poly::linear(a[(free[r], free[c])], b[(free[r], free[c])]),
        |r| Poly::linear(-a_s[free[r]], -b_s[free[r]]),
    );
    let mut x_poly = [Poly::ZERO; 4];
    for (i, xp) in x_poly.iter_mut().enumerate() {
        *xp = d.scale(face.sign[i]);
    }
    for (k, &i) in free.iter().enumerate() {
        x_poly[i] = n[k];
    }
    let mut g = Poly::ZERO;
    for r in 0..4 {
        g = g.add(&x_poly[r].mul(&x_poly[r]).scale(b[(r, r)]));
        for c in r + 1..4 {
            g = g.add(&x_poly[r].mul(&x_poly[c]).scale(2.0 * b[(r, c)]));
        }
    }
    for &mu in real_roots(&g).as_slice() {
        let dv = d.eval(mu);
        let t: [f64; 3] = std::array::from_fn(|k| n[k].eval(mu) / dv);
        if dv != 0.0 && t[..face.m].iter().all(|v| v.is_finite()) {
            best.consider(onto_constraint(place(&t[..face.m]), b, free), Some(mu));
        }
    }
    // Points where the constraint is singular on the face.
    let (n, d) = adjugate_solve(
        face.m,
        |r, c| Poly::linear(b[(free[r], free[c])], 0.0),
        |r| Poly::linear(-b_s[free[r]], 0.0),
    );
    let dv = d.eval(0.0);
    if dv != 0.0 {
        let t: [f64; 3] = std::array::from_fn(|k| n[k].eval(0.0) / dv);
        best.consider(onto_constraint(place(&t[..face.m]), b, free), None);
    }
}

/// A Lagrange point back onto the constraint x^T B x = 0: a few Newton steps along its gradient
/// in the free coils. The multiplier is a root of a polynomial of degree 4 or 6 whose
/// coefficients can span several decades, so t = N(mu) / d(mu) can miss the constraint by more
/// than the feasibility test allows (1e-9), and a true maximum was thrown away (issue 14: 19 %
/// short at (-1062, 5) um, 0 deg; the wgpu shader already polished its roots so).
fn onto_constraint(mut x: Vector4<f64>, b: &Matrix4<f64>, free: &[usize]) -> Vector4<f64> {
    for _ in 0..3 {
        let bx = b * x;
        let c = x.dot(&bx);
        let mut grad = Vector4::zeros();
        for &f in free {
            grad[f] = 2.0 * bx[f];
        }
        let n2 = grad.norm_squared();
        if c == 0.0 || n2 == 0.0 || !c.is_finite() {
            break;
        }
        x -= grad * (c / n2);
    }
    x
}

/// The largest scaled force along unit `u` and its scaled currents, exactly (to rounding).
///
/// Problem (PHYSICS.md "Force on the particle": F_k(I) = I^T Q_k I): with A = u_x Q_x + u_y Q_y
/// and B = v_x Q_x + v_y Q_y for v = u turned by 90 deg,
///
///   maximise r = x^T A x  subject to  x^T B x = 0,  |x_i| <= 1,
///
/// a nonconvex quadratic program in four variables. Since F(s x) = s^2 F(x), the maximum has
/// at least one coil at its limit, so it lies on a face of the box with 1 to 3 free coils, and
/// every face is searched:
///
/// - one free coil t: x^T B x = 0 is a quadratic in t, solved in closed form;
/// - two or three free coils t: a maximum inside the face is a Lagrange point,
///   (A + mu B)_ff t = -(A + mu B)_fp s for the pinned signs s, so t = N(mu) / d(mu) by the
///   adjugate, and x^T B x = 0 becomes a polynomial of degree 2m in mu (4 or 6), whose real
///   roots give every candidate; points where the constraint's gradient vanishes on the face
///   (B_ff t = -B_fp s) are added, as the Lagrange condition does not cover them.
///
/// Edges of a face belong to smaller faces, and the interior of the box holds no maximum, so
/// the best of these candidates is the global maximum. Mirror images (F(-x) = F(x)) are
/// searched once.
///
/// Branch and bound, still exact: on the ray x^T B x = 0, so r = x^T (A + mu B) x for every mu,
/// and [`face_bound`] of A and of A + mu_best B (the multiplier of the best point so far) bound
/// what a face can give. Faces are searched by decreasing bound, the face of `prefer` (the
/// previous answer) first, and a face whose bound is below the best found is skipped: it can
/// hold neither a better point nor a tie.
fn max_force_exact(
    s: &Scaled,
    u: Vector2<f64>,
    prefer: Option<Vector4<f64>>,
) -> Option<(Vector4<f64>, f64)> {
    let v = Vector2::new(-u.y, u.x);
    let a = s.q[0] * u.x + s.q[1] * u.y;
    let b = s.q[0] * v.x + s.q[1] * v.y;
    let mut best = Best {
        a: &a,
        b: &b,
        prefer,
        found: None,
        mu: None,
    };
    let mut order: [(f64, u8); FACES.len()] =
        std::array::from_fn(|k| (face_bound(&a, &FACES[k]), k as u8));
    if let Some(k) = prefer.as_ref().and_then(face_of) {
        order[k].0 = f64::INFINITY;
    }
    order.sort_unstable_by(|p, q| q.0.total_cmp(&p.0));
    for &(bound, k) in &order {
        if bound < best.prune_below() {
            break;
        }
        let face = &FACES[k as usize];
        if let Some(mu) = best.mu {
            if face_bound(&(a + b * mu), face) < best.prune_below() {
                continue;
            }
        }
        search_face(face, &a, &b, &mut best);
    }
    best.found
}

impl OptimalAllocator {
    /// Largest scaled force along unit `u`, with its scaled currents ([`max_force_exact`]).
    /// The previous answer only breaks ties (symmetric points of the rig), so that the
    /// currents stay on one branch from call to call; it never stands in for the search.
    fn max_scaled(&mut self, s: &Scaled, u: Vector2<f64>) -> Option<(Vector4<f64>, f64)> {
        let prefer = self.previous_max.map(|x| x / s.limit_a);
        let best = max_force_exact(s, u, prefer);
        self.previous_max = best.map(|(x, _)| x * s.limit_a);
        best
    }

    /// Flip to the mirror solution nearer the previous currents (same force).
    fn align(&self, s: &Scaled, x: Vector4<f64>) -> Vector4<f64> {
        match self.previous {
            Some(prev) if (prev / s.limit_a).dot(&x) < 0.0 => -x,
            _ => x,
        }
    }
}

impl Allocator for OptimalAllocator {
    fn name(&self) -> &'static str {
        "optimal"
    }

    fn allocate(&mut self, map: &ForceMap, request_n: Vector2<f64>) -> Allocation {
        let magnitude = request_n.norm();
        if !(magnitude.is_finite() && magnitude > 0.0) {
            self.previous = None;
            return Allocation {
                requested_n: request_n,
                ..Allocation::zero()
            };
        }
        let s = Scaled::new(map);
        let u = request_n / magnitude;
        let f = request_n / s.force_scale;
        let w = self.smoothing;
        let previous = self.previous.map(|p| p / s.limit_a);

        // Warm: continue from the previous answer, rescaled towards the new magnitude.
        if let Some(prev) = previous {
            let fp = s.force(&prev);
            if fp.dot(&u) > 0.0 {
                let seed = prev * (f.norm() / fp.norm()).sqrt();
                if let Some(x) = least_current_from(&s, f, prev, w, seed) {
                    let x = self.align(&s, x);
                    self.previous = Some(x * s.limit_a);
                    return Allocation::evaluate(map, request_n, request_n, s.currents(&x), false);
                }
            }
        }
        // Cold, or the warm start failed: from the largest force in this direction.
        let Some((x_max, r_max)) = self.max_scaled(&s, u) else {
            self.previous = None;
            return Allocation {
                requested_n: request_n,
                residual_n: magnitude,
                saturated: true,
                ..Allocation::zero()
            };
        };
        let r = f.norm();
        let (x, target, saturated) = if r >= r_max {
            (x_max, u * r_max * s.force_scale, r > r_max * (1.0 + 1e-9))
        } else {
            let seed = x_max * (r / r_max).sqrt();
            let anchor = previous.unwrap_or(seed);
            let x = least_current_from(&s, f, anchor, w, seed).unwrap_or(seed);
            (x, request_n, false)
        };
        let x = self.align(&s, x);
        self.previous = Some(x * s.limit_a);
        Allocation::evaluate(map, request_n, target, s.currents(&x), saturated)
    }

    fn max_force(&mut self, map: &ForceMap, direction: Vector2<f64>) -> Allocation {
        let n = direction.norm();
        if !(n.is_finite() && n > 0.0) {
            return Allocation::zero();
        }
        let s = Scaled::new(map);
        let u = direction / n;
        match self.max_scaled(&s, u) {
            Some((x, r)) => {
                let x = self.align(&s, x);
                let target = u * r * s.force_scale;
                Allocation::evaluate(map, direction, target, s.currents(&x), true)
            }
            None => Allocation {
                requested_n: direction,
                saturated: true,
                ..Allocation::zero()
            },
        }
    }

    fn reset(&mut self) {
        self.previous = None;
        self.previous_max = None;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn from_roots(roots: &[f64]) -> Poly {
        let one = Poly {
            c: [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            len: 1,
        };
        roots
            .iter()
            .fold(one, |p, &r| p.mul(&Poly::linear(-r, 1.0)))
    }

    #[test]
    fn real_roots_finds_every_real_root_once() {
        let cases: [&[f64]; 4] = [
            &[1.0, -2.0, 3.0, 0.5, -4.0, 10.0],
            &[1.0, 1.0, -1.0, 2.0],
            &[-3.0, 1e-3, 2e3],
            &[0.25, -0.25, 7.0, -7.0, 0.0, 1.0],
        ];
        for want in cases {
            let mut got = real_roots(&from_roots(want)).as_slice().to_vec();
            got.sort_by(f64::total_cmp);
            got.dedup_by(|a, b| (*a - *b).abs() < 1e-7);
            let mut want = want.to_vec();
            want.sort_by(f64::total_cmp);
            want.dedup();
            assert_eq!(got.len(), want.len(), "{got:?} vs {want:?}");
            for (g, w) in got.iter().zip(&want) {
                assert!(
                    (g - w).abs() < 1e-7 * (1.0 + w.abs()),
                    "{got:?} vs {want:?}"
                );
            }
        }
        // x^2 + 1 and (x^2 + 1)(x^2 + 4): none.
        let p = Poly::linear(1.0, 0.0).add(&Poly::linear(0.0, 1.0).mul(&Poly::linear(0.0, 1.0)));
        let got = real_roots(&p.mul(&p.add(&Poly::linear(3.0, 0.0))));
        let got = got.as_slice();
        assert!(got.is_empty(), "{got:?}");
    }

    #[test]
    fn largest_force_lies_along_the_direction() {
        let map = ForceMap {
            q: [
                Matrix4::from_fn(|i, j| {
                    if i == j {
                        [1.0, -1.0, 0.5, 0.5][i]
                    } else {
                        0.1
                    }
                }),
                Matrix4::from_fn(|i, j| {
                    if i == j {
                        [0.5, 0.5, 1.0, -1.0][i]
                    } else {
                        -0.05
                    }
                }),
            ],
            limit_a: 1.0,
            drag_n_s_per_m: 1.0,
            position_um: Vector2::zeros(),
        };
        let s = Scaled::new(&map);
        for deg in (0..360).step_by(15) {
            let (sn, cs) = (deg as f64).to_radians().sin_cos();
            let u = Vector2::new(cs, sn);
            let (x, r) = max_force_exact(&s, u, None).expect("some force along every direction");
            let f = s.force(&x);
            assert!((f - u * r).norm() < 1e-9 * r, "{deg}: {f:?} vs {r}");
            assert!(x.amax() <= 1.0 && x.amax() >= 1.0 - 1e-12, "{x:?}");
        }
    }
}
