//! The thesis's Luenberger observer (Part II section II-D), with its matrices derived from the
//! physical parameters.
//!
//! Model (thesis eqs. 10-13), per axis, state `x = [v, p]`:
//! `A_c = [[-C_d/m, 0], [1, 0]]`, `B_c = [1/m, 0]`, `y = [0 1] x`. Discretised exactly over
//! the sample time T (eqs. 17-18) with `a = C_d / m`, `e = exp(-a T)`:
//!
//! ```text
//! G = [[e, 0], [(1 - e) / a, 1]],   H = [(1 - e) / C_d, (T - (1 - e) / a) / C_d]
//! ```
//!
//! The observer is eq. 14 in its usual sign, `x^(k+1) = G x^(k) + H u(k) + L (y(k) - C x^(k))`,
//! with the gain L placing the two eigenvalues of `G - L C` at the configured poles:
//! `L2 = e + 1 - (p1 + p2)`, `L1 = (p1 p2 - e (1 - L2)) / G21`.
//!
//! Where the thesis is off (PHYSICS.md): its C_d = 0.94e-6 N s/m is right for r = 50 um, but
//! its m = 1.27e-6 is the mass in grams of a 60 um-radius sphere used as kilograms, so its
//! `C_d / m` is 0.74 1/s instead of ~1000 1/s; and its G (eq. 20) is what T = 0.11 s gives
//! with those numbers, not its 0.1 s loop. With the real mass (plus added mass) `e` is
//! practically 0 at any loop period above a few ms: the velocity follows the force within the
//! tick. The thesis's bilinear approximation of the exponential (eq. 19) is useless there: at
//! a T = 30 times the time constant it gives e ~ -0.88, an oscillating velocity. Hence the
//! exact exponential here.
//!
//! The model has no drift state, so a steady fluid drift is seen only through the gain: the
//! observer is kept for comparison; the [`super::KalmanEstimator`] is the one to use.
//!
//! Pure: nalgebra only; imports nothing from tokio, axum, serialport or wgpu.

use nalgebra::{Matrix2, Vector2};

use super::kalman_estimator::EstimatorError;
use crate::physics::BeadModel;

/// Exact discretisation (thesis eqs. 17-18) of the bead model for drag `drag_n_s_per_m`,
/// mass `mass_kg` and sample time `dt_s`, in SI units: (G, H).
pub fn discretise(drag_n_s_per_m: f64, mass_kg: f64, dt_s: f64) -> (Matrix2<f64>, Vector2<f64>) {
    let a = drag_n_s_per_m / mass_kg;
    let e = (-a * dt_s).exp();
    let g = Matrix2::new(e, 0.0, (1.0 - e) / a, 1.0);
    let h = Vector2::new(
        (1.0 - e) / drag_n_s_per_m,
        (dt_s - (1.0 - e) / a) / drag_n_s_per_m,
    );
    (g, h)
}

/// The gain placing the eigenvalues of `G - L C` (C = [0 1]) at `poles`.
pub fn gain_for_poles(g: &Matrix2<f64>, poles: [f64; 2]) -> Result<Vector2<f64>, EstimatorError> {
    let [p1, p2] = poles;
    if !poles.iter().all(|p| p.is_finite() && p.abs() < 1.0) {
        return Err(EstimatorError::Poles {
            poles,
            reason: "each pole must lie inside the unit circle",
        });
    }
    let (e, g21) = (g[(0, 0)], g[(1, 0)]);
    if !(g21.abs() > 0.0 && g21.is_finite()) {
        return Err(EstimatorError::Poles {
            poles,
            reason: "the position does not see the velocity (G21 = 0): not observable",
        });
    }
    let l2 = e + 1.0 - (p1 + p2);
    let l1 = (p1 * p2 - e * (1.0 - l2)) / g21;
    Ok(Vector2::new(l1, l2))
}

/// The observer, both axes, in um and um/s.
pub struct LuenbergerObserver {
    g: Matrix2<f64>,
    /// H scaled to um/s and um per newton.
    h_um: Vector2<f64>,
    l: Vector2<f64>,
    /// Per axis [v_um_s, p_um].
    x: [Vector2<f64>; 2],
    initialised: bool,
}

impl LuenbergerObserver {
    /// For `bead` at sample time `dt_s` with closed-loop `poles`.
    pub fn new(bead: &BeadModel, dt_s: f64, poles: [f64; 2]) -> Result<Self, EstimatorError> {
        if !(dt_s.is_finite() && dt_s > 0.0) {
            return Err(EstimatorError::BadInput {
                what: "dt_s",
                value: dt_s,
                positive: true,
            });
        }
        let (g, h) = discretise(bead.drag_n_s_per_m, bead.effective_mass_kg, dt_s);
        let l = gain_for_poles(&g, poles)?;
        Ok(LuenbergerObserver {
            g,
            h_um: h * 1e6,
            l,
            x: [Vector2::zeros(); 2],
            initialised: false,
        })
    }

    pub fn matrices(&self) -> (Matrix2<f64>, Vector2<f64>, Vector2<f64>) {
        (self.g, self.h_um * 1e-6, self.l)
    }

    /// One sample: `measured_um` is y(k), `force_n` is u(k), the force applied from now until
    /// the next sample. Returns the estimate for the next sample (velocity [um/s], position
    /// [um]), as eq. 14 gives it.
    pub fn step(
        &mut self,
        force_n: Vector2<f64>,
        measured_um: Vector2<f64>,
    ) -> Result<(Vector2<f64>, Vector2<f64>), EstimatorError> {
        for (what, v) in [
            ("force x [N]", force_n.x),
            ("force y [N]", force_n.y),
            ("measured x [um]", measured_um.x),
            ("measured y [um]", measured_um.y),
        ] {
            if !v.is_finite() {
                return Err(EstimatorError::BadInput {
                    what,
                    value: v,
                    positive: false,
                });
            }
        }
        if !self.initialised {
            self.x = [
                Vector2::new(0.0, measured_um.x),
                Vector2::new(0.0, measured_um.y),
            ];
            self.initialised = true;
        }
        for k in 0..2 {
            let innovation = measured_um[k] - self.x[k][1];
            self.x[k] = self.g * self.x[k] + self.h_um * force_n[k] + self.l * innovation;
        }
        Ok(self.estimate())
    }

    /// (velocity [um/s], position [um]) for the coming sample.
    pub fn estimate(&self) -> (Vector2<f64>, Vector2<f64>) {
        (
            Vector2::new(self.x[0][0], self.x[1][0]),
            Vector2::new(self.x[0][1], self.x[1][1]),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::physics::{ParticleConfig, WaterConfig};

    #[test]
    fn thesis_constants_reproduce_eq_20_at_0_11_s() {
        // Thesis Part II eqs. 20-21 with C_d = 0.94e-6, m = 1.27e-6: G and H come out at
        // T = 0.11 s (not the 0.1 s loop).
        let (g, h) = discretise(0.94e-6, 1.27e-6, 0.11);
        assert!((g[(0, 0)] - 0.9218).abs() < 5e-4, "{g}");
        assert!((g[(1, 0)] - 0.1056).abs() < 5e-4, "{g}");
        assert!((h[0] / 1e4 - 8.3182).abs() < 0.01, "{h}");
        assert!((h[1] / 1e4 - 0.4637).abs() < 0.01, "{h}");
    }

    #[test]
    fn poles_are_where_they_were_put() {
        let bead = BeadModel::new(&ParticleConfig::default(), &WaterConfig::default(), 100.0);
        let obs = LuenbergerObserver::new(&bead, 1.0 / 30.0, [0.5, 0.6]).unwrap();
        let (g, _, l) = obs.matrices();
        let m = g - Matrix2::new(0.0, l[0], 0.0, l[1]);
        let tr = m.trace();
        let det = m.determinant();
        assert!((tr - 1.1).abs() < 1e-9 && (det - 0.3).abs() < 1e-9, "{m}");
        assert!(LuenbergerObserver::new(&bead, 1.0 / 30.0, [1.2, 0.5]).is_err());
    }

    #[test]
    fn converges_on_a_steady_force() {
        let bead = BeadModel::new(&ParticleConfig::default(), &WaterConfig::default(), 100.0);
        let dt = 0.05;
        let mut obs = LuenbergerObserver::new(&bead, dt, [0.3, 0.4]).unwrap();
        let force = Vector2::new(50e-6 * bead.drag_n_s_per_m, 0.0);
        let mut p = Vector2::zeros();
        let mut v = Vector2::zeros();
        for _ in 0..100 {
            (v, _) = obs.step(force, p).unwrap();
            p += Vector2::new(50.0, 0.0) * dt;
        }
        assert!((v.x - 50.0).abs() < 0.5, "{v}");
    }
}
