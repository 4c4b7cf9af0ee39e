//! Seeded random forcing of the twin, each integrated exactly so any step length is stable.
//!
//! - Fluid drift (heating by the microscope lamp, air moving over the surface): an
//!   Ornstein–Uhlenbeck velocity per axis, u' = u e^{-h/T} + sigma sqrt(1 - e^{-2h/T}) xi,
//!   stationary standard deviation sigma and correlation time T (PHYSICS.md: 15 um/s, 3 s).
//! - A steady surface flow structured in space (PHYSICS.md: "surface flows are structured in
//!   space"): a Rankine vortex (solid-body rotation inside its core radius R, u_theta = U r / R;
//!   outside u_theta = U R / r) plus a plane shear u_x = g y. Exact per position, no state.
//! - The bead's own motion under a constant force over a step, with Brownian forcing: the
//!   Langevin equation m dv = (F - c (v - u)) dt + sqrt(2 c k T) dW, solved exactly (Gillespie,
//!   "Exact numerical simulation of the Ornstein–Uhlenbeck process and its integral",
//!   Phys. Rev. E 54, 2084, 1996). With gamma = c / m, e = e^{-gamma h}, D = kT / c and the drag
//!   terminal velocity v_inf = u + F / c:
//!   - v' = v_inf + (v - v_inf) e + dv, x' = x + v_inf h + (v - v_inf)(1 - e)/gamma + dx,
//!   - var(dv) = (kT/m)(1 - e^2), var(dx) = (D/gamma)(2 gamma h - 3 + 4e - e^2),
//!     cov(dx, dv) = D (1 - e)^2.

use nalgebra::Vector2;
use rand::Rng;
use rand_distr::StandardNormal;

/// A 2-D Ornstein–Uhlenbeck velocity, started from its stationary distribution.
#[derive(Clone, Debug)]
pub struct OrnsteinUhlenbeck {
    sigma: f64,
    correlation_s: f64,
    value: Vector2<f64>,
}

impl OrnsteinUhlenbeck {
    pub fn new(sigma: f64, correlation_s: f64, rng: &mut impl Rng) -> Self {
        let value = Vector2::new(rng.sample(StandardNormal), rng.sample(StandardNormal)) * sigma;
        OrnsteinUhlenbeck {
            sigma,
            correlation_s,
            value,
        }
    }

    pub fn value(&self) -> Vector2<f64> {
        self.value
    }

    pub fn step(&mut self, h_s: f64, rng: &mut impl Rng) {
        if self.sigma == 0.0 {
            return;
        }
        let decay = (-h_s / self.correlation_s).exp();
        let spread = self.sigma * (1.0 - decay * decay).max(0.0).sqrt();
        let xi = Vector2::new(rng.sample(StandardNormal), rng.sample(StandardNormal));
        self.value = self.value * decay + xi * spread;
    }
}

/// The steady, spatially varying part of the surface flow (`[sim.disturbances]` `flow_*`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SurfaceFlow {
    /// Azimuthal speed at the core radius, counter-clockwise [m/s].
    pub vortex_m_s: f64,
    pub vortex_radius_m: f64,
    pub vortex_centre_m: Vector2<f64>,
    /// u_x = shear y [1/s].
    pub shear_per_s: f64,
}

impl SurfaceFlow {
    pub fn new(config: &crate::config::DisturbanceConfig) -> Self {
        SurfaceFlow {
            vortex_m_s: config.flow_vortex_um_s * 1e-6,
            vortex_radius_m: config.flow_vortex_radius_um * 1e-6,
            vortex_centre_m: Vector2::new(config.flow_vortex_x_um, config.flow_vortex_y_um) * 1e-6,
            shear_per_s: config.flow_shear_per_s,
        }
    }

    pub fn is_still(&self) -> bool {
        self.vortex_m_s == 0.0 && self.shear_per_s == 0.0
    }

    /// The water's velocity at `p_m` [m/s].
    pub fn velocity(&self, p_m: Vector2<f64>) -> Vector2<f64> {
        let mut u = Vector2::new(self.shear_per_s * p_m.y, 0.0);
        if self.vortex_m_s != 0.0 {
            let r = p_m - self.vortex_centre_m;
            let d = r.norm();
            if d > 0.0 {
                let speed = if d <= self.vortex_radius_m {
                    self.vortex_m_s * d / self.vortex_radius_m
                } else {
                    self.vortex_m_s * self.vortex_radius_m / d
                };
                u += Vector2::new(-r.y, r.x) / d * speed;
            }
        }
        u
    }
}

/// Coefficients of the exact Langevin step for one bead and one step length.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LangevinStep {
    pub h_s: f64,
    decay: f64,
    /// (1 - e) / gamma [s].
    relax_s: f64,
    sigma_v: f64,
    /// dx = a dv_unit + b xi2.
    dx_from_dv: f64,
    dx_own: f64,
}

impl LangevinStep {
    /// `gamma_per_s` = c / m_eff; `diffusion_m2_s` = kT / c; `thermal` switches the noise.
    pub fn new(h_s: f64, gamma_per_s: f64, diffusion_m2_s: f64, thermal: bool) -> Self {
        let g = gamma_per_s;
        let e = (-g * h_s).exp();
        let relax_s = -(-g * h_s).exp_m1() / g;
        let (mut sigma_v, mut dx_from_dv, mut dx_own) = (0.0, 0.0, 0.0);
        if thermal && diffusion_m2_s > 0.0 {
            let gh = g * h_s;
            // kT/m = D gamma.
            let var_v = diffusion_m2_s * g * (1.0 - e * e);
            // 2gh - 3 + 4e - e^2 cancels for small gh: its series is (2/3)(gh)^3 - (1/2)(gh)^4.
            let bracket = if gh < 1e-3 {
                (2.0 / 3.0) * gh.powi(3) - 0.5 * gh.powi(4)
            } else {
                2.0 * gh - 3.0 + 4.0 * e - e * e
            };
            let var_x = diffusion_m2_s / g * bracket;
            let cov = diffusion_m2_s * (1.0 - e) * (1.0 - e);
            sigma_v = var_v.max(0.0).sqrt();
            if sigma_v > 0.0 {
                dx_from_dv = cov / sigma_v;
                dx_own = (var_x - dx_from_dv * dx_from_dv).max(0.0).sqrt();
            }
        }
        LangevinStep {
            h_s,
            decay: e,
            relax_s,
            sigma_v,
            dx_from_dv,
            dx_own,
        }
    }

    /// Advance position and velocity with the terminal velocity `v_inf` held over the step.
    pub fn apply(
        &self,
        position: &mut Vector2<f64>,
        velocity: &mut Vector2<f64>,
        v_inf: Vector2<f64>,
        rng: &mut impl Rng,
    ) {
        let excess = *velocity - v_inf;
        *position += v_inf * self.h_s + excess * self.relax_s;
        *velocity = v_inf + excess * self.decay;
        if self.sigma_v > 0.0 {
            for axis in 0..2 {
                let xi1: f64 = rng.sample(StandardNormal);
                let xi2: f64 = rng.sample(StandardNormal);
                velocity[axis] += self.sigma_v * xi1;
                position[axis] += self.dx_from_dv * xi1 + self.dx_own * xi2;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_xoshiro::Xoshiro256PlusPlus;

    #[test]
    fn ou_has_its_stationary_spread_and_correlation() {
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(7);
        let mut ou = OrnsteinUhlenbeck::new(15.0, 3.0, &mut rng);
        let h = 0.1;
        let (mut sum2, mut lag_sum, n) = (0.0, 0.0, 200_000);
        let mut prev = ou.value().x;
        for _ in 0..n {
            ou.step(h, &mut rng);
            let v = ou.value().x;
            sum2 += v * v;
            lag_sum += v * prev;
            prev = v;
        }
        let var = sum2 / n as f64;
        assert!((var.sqrt() - 15.0).abs() < 0.6, "sigma {}", var.sqrt());
        let rho = lag_sum / n as f64 / var;
        assert!(
            (rho - (-h / 3.0f64).exp()).abs() < 0.01,
            "lag-1 correlation {rho}"
        );
    }

    #[test]
    fn langevin_diffuses_at_the_stokes_einstein_rate() {
        // Free bead: <dx^2> = 2 D t over many velocity relaxation times.
        let (gamma, d) = (1.0 / 1.06e-3, 4.4e-15);
        let h = 1e-3;
        let step = LangevinStep::new(h, gamma, d, true);
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(3);
        let (steps, walkers) = (200, 2000);
        let mut msd = 0.0;
        for _ in 0..walkers {
            let (mut x, mut v) = (Vector2::zeros(), Vector2::zeros());
            // Start from thermal velocity.
            v += Vector2::new(rng.sample::<f64, _>(StandardNormal), 0.0) * (d * gamma).sqrt();
            for _ in 0..steps {
                step.apply(&mut x, &mut v, Vector2::zeros(), &mut rng);
            }
            msd += x.x * x.x;
        }
        let expected = 2.0 * d * (steps as f64 * h);
        let ratio = msd / walkers as f64 / expected;
        assert!((ratio - 1.0).abs() < 0.1, "msd ratio {ratio}");
    }

    #[test]
    fn without_noise_a_constant_force_gives_the_exact_relaxation() {
        let gamma = 1.0 / 1e-3;
        let step = LangevinStep::new(0.05, gamma, 0.0, false);
        let (mut x, mut v) = (Vector2::zeros(), Vector2::zeros());
        let vt = Vector2::new(2e-4, 0.0);
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(1);
        step.apply(&mut x, &mut v, vt, &mut rng);
        let expected_x = 2e-4 * (0.05 - (1.0 - (-50.0f64).exp()) / gamma);
        assert!((x.x - expected_x).abs() < 1e-15);
        assert!((v.x - 2e-4).abs() < 1e-12);
    }
}
