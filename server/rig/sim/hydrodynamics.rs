//! The water's part in the twin beyond each bead's own Stokes drag: the flow a moving bead
//! entrains at the others, the floor under a bead that has sunk, and the viscosity's fall with
//! temperature as the coils warm the water. Pure formulas, SI units; each cites its source.

use nalgebra::Vector2;

/// Velocity of the water at `r_m` (from the centre of a sphere of radius `radius_m` moving at
/// `u_m_s` through the water) in the Stokeslet far field (PHYSICS.md; the Oseen tensor of the
/// force 6 pi eta a U): u = (3a / 4r)(U + (U . r^) r^), so 1.5 (a/r) U along the motion and
/// 0.75 (a/r) U across it. Closer than `contact_m` (the two beads touching) the value at
/// contact distance along the same direction is used: the far field is meaningless inside a
/// bead, and contacts are handled by the contact forces.
pub fn stokeslet_velocity(
    u_m_s: Vector2<f64>,
    radius_m: f64,
    r_m: Vector2<f64>,
    contact_m: f64,
) -> Vector2<f64> {
    let d = r_m.norm();
    if d == 0.0 {
        return Vector2::zeros();
    }
    let n = r_m / d;
    let d = d.max(contact_m);
    (u_m_s + n * u_m_s.dot(&n)) * (0.75 * radius_m / d)
}

/// Drag of a sphere translating parallel to a plane wall, relative to Stokes's, at a gap
/// `gap_m` between sphere and wall much smaller than its radius: Goldman, Cox & Brenner's
/// lubrication asymptote f = 0.9588 - (8/15) ln(gap / a) (Chem. Eng. Sci. 22, 637, 1967, their
/// eq. 2.65 with the constant fitted to their exact bispherical solution). 2.2 at a gap of a/10,
/// 3.4 at a/100 (PHYSICS.md: "2-3.5x Stokes").
pub fn floor_drag_factor(gap_m: f64, radius_m: f64) -> f64 {
    0.9588 - (8.0 / 15.0) * (gap_m / radius_m).ln()
}

/// Terminal velocity over the floor of a bead with drag `drag_n_s_per_m` (the floor's), pushed
/// by `drive_n` (the in-plane force on it plus the drag of the water moving past it at rest),
/// held by Coulomb friction `stiction_n`: at rest while |drive| <= stiction, else sliding
/// with the friction opposing: v = (drive - stiction drive^) / c.
pub fn floor_velocity(drive_n: Vector2<f64>, drag_n_s_per_m: f64, stiction_n: f64) -> Vector2<f64> {
    let f = drive_n.norm();
    if f <= stiction_n || f == 0.0 {
        return Vector2::zeros();
    }
    drive_n * ((f - stiction_n) / f / drag_n_s_per_m)
}

/// The water's temperature rise above what the model assumes, driven by the coils' heat: a
/// first-order lag towards `kelvin_per_watt` times the power, integrated exactly per step.
#[derive(Clone, Debug, PartialEq)]
pub struct WaterHeating {
    pub rise_k: f64,
    kelvin_per_watt: f64,
    time_constant_s: f64,
    viscosity_per_k: f64,
}

impl WaterHeating {
    pub fn new(config: &crate::config::ThermalConfig) -> Self {
        WaterHeating {
            rise_k: config.start_rise_k,
            kelvin_per_watt: config.kelvin_per_watt,
            time_constant_s: config.time_constant_s,
            viscosity_per_k: config.viscosity_per_k,
        }
    }

    /// Advance by `h_s` with `power_w` dissipated over it: dT/dt = (k P - T) / tau, exactly.
    pub fn step(&mut self, h_s: f64, power_w: f64) {
        let steady = self.kelvin_per_watt * power_w;
        self.rise_k = steady + (self.rise_k - steady) * (-h_s / self.time_constant_s).exp();
    }

    /// Viscosity relative to the model's: exp(c dT), c = -0.024 /K by default (water near
    /// 20 C: 1.002 mPa s at 20 C, 0.890 at 25 C, i.e. -2.4 %/K).
    pub fn viscosity_ratio(&self) -> f64 {
        (self.viscosity_per_k * self.rise_k).exp()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_stokeslet_is_one_and_a_half_a_over_r_along_and_three_quarters_across() {
        let (a, d) = (50e-6, 500e-6);
        let u = Vector2::new(340e-6, 0.0);
        let along = stokeslet_velocity(u, a, Vector2::new(d, 0.0), 2.0 * a);
        assert!((along.x - 1.5 * a / d * u.x).abs() < 1e-18 && along.y == 0.0);
        let across = stokeslet_velocity(u, a, Vector2::new(0.0, -d), 2.0 * a);
        assert!((across.x - 0.75 * a / d * u.x).abs() < 1e-18 && across.y.abs() < 1e-20);
        // PHYSICS.md: 25-50 um/s at 0.5-1 mm from a bead at 340 um/s.
        assert!((along.x * 1e6 - 51.0).abs() < 0.1, "{}", along.x * 1e6);
        let far = stokeslet_velocity(u, a, Vector2::new(0.0, 1e-3), 2.0 * a);
        assert!((far.x * 1e6 - 12.75).abs() < 0.01);
        // Inside contact it keeps the contact value.
        let inside = stokeslet_velocity(u, a, Vector2::new(60e-6, 0.0), 100e-6);
        let at = stokeslet_velocity(u, a, Vector2::new(100e-6, 0.0), 100e-6);
        assert_eq!(inside, at);
    }

    #[test]
    fn goldman_cox_brenner_gives_two_to_three_and_a_half_times_stokes() {
        let a = 50e-6;
        assert!((floor_drag_factor(a / 10.0, a) - 2.187).abs() < 1e-3);
        assert!((floor_drag_factor(a / 100.0, a) - 3.415).abs() < 1e-3);
    }

    #[test]
    fn stiction_holds_below_its_force_and_takes_its_share_above() {
        let c = 1e-6;
        assert_eq!(
            floor_velocity(Vector2::new(3e-11, 4e-11), c, 5e-11),
            Vector2::zeros()
        );
        let v = floor_velocity(Vector2::new(6e-11, 8e-11), c, 5e-11);
        assert!((v - Vector2::new(3e-5, 4e-5)).norm() < 1e-15, "{v}");
    }
}
