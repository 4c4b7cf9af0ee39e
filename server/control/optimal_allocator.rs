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
//! Both problems are solved in scaled units (currents over the limit, forces over a reference)
//! by Newton's method on their KKT conditions with an active set for the current limits:
//!
//! - **least current** for a force f: free coils satisfy (1 + w) x - w x_prev - 2 sum_k l_k Q_k x = 0
//!   and F(x) = f; coils at a limit stay there while their multiplier has the right sign.
//! - **largest force along u**: maximise r subject to F(x) = r u; free coils satisfy
//!   sum_k m_k (Q_k x) = 0 with 1 + m . u = 0. The maximum lies on the boundary of the box
//!   (F grows with the square of the scale), so at least one coil is at its limit. Every
//!   candidate with three coils at a limit and one free is found in closed form (a quadratic in
//!   the free current); the best few, and the previous answer, are then polished by Newton,
//!   which may take a coil off its limit.
//!
//! Newton steps are Gauss–Newton steps with a tiny Levenberg damping, so the symmetric points of
//! the rig (where a multiplier is undetermined) do not break the solve.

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
    previous_max: Option<(Vector2<f64>, Vector4<f64>)>,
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

/// Largest force along `u`: Newton on the KKT system from `x0`.
/// Unknowns z = (x0..x3, r, m_x, m_y). Returns (x, r).
fn max_force_from(s: &Scaled, u: Vector2<f64>, x0: Vector4<f64>) -> Option<(Vector4<f64>, f64)> {
    let mut active = active_from(&x0);
    if active.iter().all(Option::is_none) {
        return None;
    }
    let x_start = x0.map(|v| v.clamp(-1.0, 1.0));
    let r0 = u.dot(&s.force(&x_start));
    let mut z = SVector::<f64, 7>::from_column_slice(&[
        x_start[0], x_start[1], x_start[2], x_start[3], r0, -u.x, -u.y,
    ]);
    for _ in 0..MAX_ACTIVE_SET_CHANGES {
        let pinned = active;
        let system = |z: &SVector<f64, 7>| {
            let x = Vector4::new(z[0], z[1], z[2], z[3]);
            let (r, m) = (z[4], Vector2::new(z[5], z[6]));
            let qx = [s.q[0] * x, s.q[1] * x];
            let mut res = SVector::<f64, 7>::zeros();
            let mut jac = SMatrix::<f64, 7, 7>::zeros();
            for i in 0..4 {
                match pinned[i] {
                    Some(sign) => {
                        res[i] = x[i] - sign;
                        jac[(i, i)] = 1.0;
                    }
                    None => {
                        res[i] = -2.0 * (m.x * qx[0][i] + m.y * qx[1][i]);
                        for c in 0..4 {
                            jac[(i, c)] = -2.0 * (m.x * s.q[0][(i, c)] + m.y * s.q[1][(i, c)]);
                        }
                        jac[(i, 5)] = -2.0 * qx[0][i];
                        jac[(i, 6)] = -2.0 * qx[1][i];
                    }
                }
            }
            res[4] = 1.0 + m.dot(&u);
            jac[(4, 5)] = u.x;
            jac[(4, 6)] = u.y;
            for k in 0..2 {
                res[5 + k] = x.dot(&qx[k]) - r * u[k];
                for c in 0..4 {
                    jac[(5 + k, c)] = 2.0 * qx[k][c];
                }
                jac[(5 + k, 4)] = -u[k];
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
        // Release a limit whose multiplier says moving inward raises the force, keeping at
        // least one coil pinned (the maximum is on the boundary).
        let m = Vector2::new(z[5], z[6]);
        let pinned_count = active.iter().filter(|a| a.is_some()).count();
        let release = (0..4)
            .filter_map(|i| {
                let sign = active[i]?;
                let g = -2.0 * (m.x * (s.q[0] * x)[i] + m.y * (s.q[1] * x)[i]);
                (g * sign < -1e-9).then_some((i, g * sign))
            })
            .min_by(|a, b| a.1.total_cmp(&b.1));
        if let (Some((i, _)), true) = (release, pinned_count > 1) {
            active[i] = None;
            continue;
        }
        let r = z[4];
        return (r > 0.0 && x.amax() <= 1.0 + BOX_SLACK).then_some((x, r));
    }
    None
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

/// Every largest-force candidate with three coils at a limit and one free, in closed form.
///
/// With coils p pinned at +-1 and coil f free at t, F_k(t) = Q_k[f][f] t^2 + 2 (Q_k p)_f t + p.Q_k p,
/// so "F along u" is one quadratic equation in t. One of each mirror pair of sign patterns is
/// enough (F(-x) = F(x)). Returns (x, r) with |t| <= 1 and r > 0, largest r first.
fn one_free_candidates(s: &Scaled, u: Vector2<f64>) -> Vec<(Vector4<f64>, f64)> {
    let perp = Vector2::new(-u.y, u.x);
    let mut out = Vec::new();
    for free in 0..4 {
        let pinned: Vec<usize> = (0..4).filter(|&i| i != free).collect();
        // Sign patterns of the three pinned coils with the first one positive.
        for pattern in 0..4u32 {
            let mut p = Vector4::zeros();
            p[pinned[0]] = 1.0;
            p[pinned[1]] = if pattern & 1 == 0 { 1.0 } else { -1.0 };
            p[pinned[2]] = if pattern & 2 == 0 { 1.0 } else { -1.0 };
            let (qp0, qp1) = (s.q[0] * p, s.q[1] * p);
            let a = Vector2::new(s.q[0][(free, free)], s.q[1][(free, free)]);
            let b = Vector2::new(2.0 * qp0[free], 2.0 * qp1[free]);
            let c = Vector2::new(p.dot(&qp0), p.dot(&qp1));
            let (qa, qb, qc) = (perp.dot(&a), perp.dot(&b), perp.dot(&c));
            let mut roots = Vec::with_capacity(2);
            if qa.abs() < 1e-14 * (qb.abs() + qc.abs()).max(1e-300) {
                if qb != 0.0 {
                    roots.push(-qc / qb);
                }
            } else {
                let disc = qb * qb - 4.0 * qa * qc;
                if disc >= 0.0 {
                    // Stable form of the quadratic formula.
                    let q = -0.5 * (qb + qb.signum() * disc.sqrt());
                    roots.push(q / qa);
                    if q != 0.0 {
                        roots.push(qc / q);
                    }
                }
            }
            for t in roots {
                if t.abs() <= 1.0 {
                    let mut x = p;
                    x[free] = t;
                    let r = u.dot(&s.force(&x));
                    if r > 0.0 {
                        out.push((x, r));
                    }
                }
            }
        }
    }
    out.sort_by(|a, b| b.1.total_cmp(&a.1));
    out
}

impl OptimalAllocator {
    /// Largest scaled force along unit `u`, with its scaled currents.
    fn max_scaled(&mut self, s: &Scaled, u: Vector2<f64>) -> Option<(Vector4<f64>, f64)> {
        let candidates = one_free_candidates(s, u);
        let mut best = candidates.first().copied();
        // The previous answer, polished, keeps the solution on its branch from tick to tick.
        if let Some((dir, x)) = self.previous_max {
            if dir.dot(&u) > 0.9 {
                if let Some((x, r)) = max_force_from(s, u, x / s.limit_a) {
                    if best.is_none_or(|(_, rb)| r >= rb) {
                        best = Some((x, r));
                    }
                }
            }
        }
        // Polish the best closed-form candidates unless the warm answer already beats them
        // (Newton may take a coil off its limit and gain force).
        let warm_won = best.is_some_and(|(_, r)| candidates.first().is_some_and(|c| r > c.1));
        if !warm_won {
            for (seed, _) in candidates.iter().take(2) {
                if let Some((x, r)) = max_force_from(s, u, *seed) {
                    if best.is_none_or(|(_, rb)| r > rb * (1.0 + 1e-9)) {
                        best = Some((x, r));
                    }
                }
            }
        }
        if let Some((x, _)) = best {
            self.previous_max = Some((u, x * s.limit_a));
        }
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

    #[test]
    fn one_free_candidates_point_along_the_direction() {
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
        let u = Vector2::new(0.6, 0.8);
        let c = one_free_candidates(&s, u);
        assert!(!c.is_empty());
        for (x, r) in &c {
            let f = s.force(x);
            assert!((f - u * *r).norm() < 1e-12, "{f:?} vs {r}");
            assert!(x.amax() <= 1.0 && x.iter().filter(|v| v.abs() == 1.0).count() >= 3);
        }
    }
}
