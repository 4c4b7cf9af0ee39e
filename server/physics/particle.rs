//! The force on a superparamagnetic bead, and the drag that balances it.
//!
//! - Induced moment m = alpha V B, capped at saturation |m| <= M_s V (thesis Part I eq. 2;
//!   PHYSICS.md "Force on the particle").
//! - Force on an induced dipole F = (m . grad) B. In the linear regime this is
//!   (alpha V / 2) grad(B^2); the thesis's eq. 3 writes alpha V grad(B^2), which double-counts.
//!   With the gradient matrix G (G_ij = dB_i/dx_j), (m . grad) B = G m.
//! - Stokes drag c v with c = 6 pi eta r times a drag factor (thesis Part I eq. 5); terminal
//!   velocity F / c.
//! - Because B is linear in the currents, each force component is a quadratic form of them:
//!   F_k = I^T Q_k I, Q_k[i][j] = (alpha V / 2)(d_k b_i . b_j + b_i . d_k b_j).
//!
//! All SI: metres, tesla, newtons, seconds.

use std::f64::consts::PI;

use nalgebra::{Matrix4, Vector2};

use super::current_loop::MU0;
use super::field_model::{CoilFields, FieldSample};
use super::physics_config::{ParticleConfig, WaterConfig};

/// Boltzmann constant [J/K].
pub const BOLTZMANN: f64 = 1.380_649e-23;

/// A bead in water: everything needed to turn a field into a velocity.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BeadModel {
    pub radius_m: f64,
    /// Effective alpha [A^2/N].
    pub alpha: f64,
    /// Saturation magnetisation [A/m].
    pub saturation_a_per_m: f64,
    /// Stokes drag coefficient including the drag factor [N s/m].
    pub drag_n_s_per_m: f64,
    /// Bead mass plus added mass [kg].
    pub effective_mass_kg: f64,
    /// Water temperature [K].
    pub temperature_k: f64,
}

impl BeadModel {
    /// The configured bead, or one of another diameter with the same material.
    pub fn new(particle: &ParticleConfig, water: &WaterConfig, diameter_um: f64) -> Self {
        let radius_m = diameter_um * 0.5e-6;
        let volume = 4.0 / 3.0 * PI * radius_m.powi(3);
        BeadModel {
            radius_m,
            alpha: particle.alpha_a2_per_n,
            saturation_a_per_m: particle.saturation_magnetization_a_per_m,
            drag_n_s_per_m: 6.0 * PI * water.viscosity_pa_s * radius_m * water.drag_factor,
            effective_mass_kg: volume
                * (particle.density_kg_m3 + water.added_mass_coefficient * water.density_kg_m3),
            temperature_k: water.temperature_k,
        }
    }

    pub fn volume_m3(&self) -> f64 {
        4.0 / 3.0 * PI * self.radius_m.powi(3)
    }

    /// Induced moment [A m^2]: alpha V B below saturation, M_s V along B above it.
    pub fn moment(&self, b_t: Vector2<f64>) -> Vector2<f64> {
        let v = self.volume_m3();
        let linear = self.alpha * b_t;
        let magnitude = linear.norm();
        if magnitude > self.saturation_a_per_m {
            linear * (self.saturation_a_per_m / magnitude) * v
        } else {
            linear * v
        }
    }

    /// Magnetic force F = (m . grad) B = G m [N].
    pub fn magnetic_force(&self, field: &FieldSample) -> Vector2<f64> {
        field.grad_t_per_m * self.moment(field.b_t)
    }

    /// Velocity at which drag balances `force_n` [m/s].
    pub fn terminal_velocity(&self, force_n: Vector2<f64>) -> Vector2<f64> {
        force_n / self.drag_n_s_per_m
    }

    /// Velocity time constant m_eff / c [s] (about 1 ms: the bead is overdamped).
    pub fn velocity_time_constant_s(&self) -> f64 {
        self.effective_mass_kg / self.drag_n_s_per_m
    }

    /// Stokes–Einstein diffusion coefficient k T / c [m^2/s].
    pub fn diffusion_m2_per_s(&self) -> f64 {
        BOLTZMANN * self.temperature_k / self.drag_n_s_per_m
    }

    /// The quadratic forms Q_x, Q_y with F_k = I^T Q_k I (linear regime, below saturation).
    pub fn force_matrices(&self, fields: &CoilFields) -> [Matrix4<f64>; 2] {
        let c = 0.5 * self.alpha * self.volume_m3();
        std::array::from_fn(|k| {
            Matrix4::from_fn(|i, j| {
                let (fi, fj) = (&fields[i], &fields[j]);
                c * (fi.grad.column(k).dot(&fj.b) + fi.b.dot(&fj.grad.column(k)))
            })
        })
    }
}

/// Force on dipole `m_target` from dipole `m_source` [N], with `r` the vector from the source
/// to the target [m]: F = 3 mu0 / (4 pi r^4) [(m_s.r^) m_t + (m_t.r^) m_s + (m_s.m_t) r^
/// - 5 (m_s.r^)(m_t.r^) r^]. Two moments in line attract; side by side they repel.
pub fn dipole_force(
    m_target: Vector2<f64>,
    m_source: Vector2<f64>,
    r: Vector2<f64>,
) -> Vector2<f64> {
    let d = r.norm();
    if d == 0.0 {
        return Vector2::zeros();
    }
    let n = r / d;
    let (ms_n, mt_n) = (m_source.dot(&n), m_target.dot(&n));
    3.0 * MU0 / (4.0 * PI * d.powi(4))
        * (m_target * ms_n + m_source * mt_n + n * (m_source.dot(&m_target) - 5.0 * ms_n * mt_n))
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Matrix2;

    fn bead() -> BeadModel {
        BeadModel::new(&ParticleConfig::default(), &WaterConfig::default(), 100.0)
    }

    #[test]
    fn force_is_half_alpha_v_grad_b_squared() {
        let b = bead();
        let field = FieldSample {
            b_t: Vector2::new(-3.3e-3, 0.4e-3),
            grad_t_per_m: Matrix2::new(-0.28, 0.02, 0.02, 0.14),
        };
        let expected = 0.5 * b.alpha * b.volume_m3() * field.grad_b_squared();
        assert!((b.magnetic_force(&field) - expected).norm() < 1e-12 * expected.norm());
    }

    #[test]
    fn moment_saturates() {
        let b = bead();
        let big = Vector2::new(1.0, 0.0); // 1 T, far beyond M_s / alpha = 25 mT
        let m = b.moment(big);
        assert!((m.norm() - b.saturation_a_per_m * b.volume_m3()).abs() < 1e-20);
    }

    #[test]
    fn time_constant_matches_physics_md() {
        // PHYSICS.md: 0.78 ms without added mass, 1.06 ms with it.
        let tau = bead().velocity_time_constant_s();
        assert!((tau - 1.06e-3).abs() < 0.02e-3, "{tau}");
    }

    #[test]
    fn aligned_dipoles_attract_side_by_side_repel() {
        let m = Vector2::new(1e-9, 0.0);
        let inline = dipole_force(m, m, Vector2::new(1e-4, 0.0));
        assert!(inline.x < 0.0, "target pulled back towards the source");
        let side = dipole_force(m, m, Vector2::new(0.0, 1e-4));
        assert!(side.y > 0.0, "target pushed away");
        // In line the force is twice as strong as side by side.
        assert!((inline.norm() / side.norm() - 2.0).abs() < 1e-12);
    }
}
