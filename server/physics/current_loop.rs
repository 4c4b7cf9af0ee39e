//! Field of one circular current filament (a single turn), per ampere.
//!
//! Loop of radius `a` in the plane z = 0, centred on the z axis, current 1 A counter-clockwise
//! seen from +z, so the field on the axis points along +z. At cylindrical (rho, z):
//!
//! - Exact (Smythe, *Static and Dynamic Electricity*, 7.10; Jackson 5.37), with
//!   m = k^2 = 4 a rho / ((a + rho)^2 + z^2) and K, E the complete elliptic integrals:
//!   - B_z   = mu0 / (2 pi sqrt((a+rho)^2 + z^2)) [K + (a^2 - rho^2 - z^2) / ((a-rho)^2 + z^2) E]
//!   - B_rho = mu0 z / (2 pi rho sqrt((a+rho)^2 + z^2)) [-K + (a^2 + rho^2 + z^2) / ((a-rho)^2 + z^2) E]
//! - Near the axis the bracket of B_rho cancels to O(m) and the division by rho amplifies the
//!   rounding, so for rho < 1e-3 sqrt(a^2 + z^2) the paraxial series is used instead, from the
//!   on-axis field B0(z) = mu0 a^2 / (2 (a^2 + z^2)^(3/2)):
//!   - B_z   = B0 - (rho^2 / 4) B0'' + (rho^4 / 64) B0''''
//!   - B_rho = -(rho / 2) B0' + (rho^3 / 16) B0'''
//!
//! Both series are truncated after terms of relative size (rho / R)^4 < 1e-12.

use std::f64::consts::PI;

use super::elliptic::complete_k_e;

/// Vacuum permeability [T m / A].
pub const MU0: f64 = 4e-7 * PI;

/// Relative distance from the axis below which the paraxial series replaces the exact formula.
pub const PARAXIAL_LIMIT: f64 = 1e-3;

/// (B_rho, B_z) [T] of a 1 A loop of radius `a_m` at (`rho_m` >= 0, `z_m`).
pub fn loop_field(a_m: f64, rho_m: f64, z_m: f64) -> (f64, f64) {
    let r2 = a_m * a_m + z_m * z_m;
    if rho_m * rho_m < PARAXIAL_LIMIT * PARAXIAL_LIMIT * r2 {
        paraxial_field(a_m, rho_m, z_m)
    } else {
        exact_field(a_m, rho_m, z_m)
    }
}

/// The elliptic-integral expressions, valid off the axis and off the wire.
pub fn exact_field(a: f64, rho: f64, z: f64) -> (f64, f64) {
    let z2 = z * z;
    let plus = (a + rho) * (a + rho) + z2;
    let minus = (a - rho) * (a - rho) + z2;
    let m = 4.0 * a * rho / plus;
    let (k, e) = complete_k_e(m);
    let root = plus.sqrt();
    let c = MU0 / (2.0 * PI * root);
    let b_z = c * (k + (a * a - rho * rho - z2) / minus * e);
    let b_rho = c * z / rho * (-k + (a * a + rho * rho + z2) / minus * e);
    (b_rho, b_z)
}

/// The paraxial series (see the module doc).
pub fn paraxial_field(a: f64, rho: f64, z: f64) -> (f64, f64) {
    let a2 = a * a;
    let z2 = z * z;
    let s = a2 + z2;
    let c = MU0 * a2 * 0.5;
    let s_32 = s.powf(-1.5);
    let s_52 = s_32 / s;
    let s_72 = s_52 / s;
    let s_92 = s_72 / s;
    let s_112 = s_92 / s;
    let b0 = c * s_32;
    let d1 = -3.0 * c * z * s_52;
    let d2 = 3.0 * c * (4.0 * z2 - a2) * s_72;
    let d3 = 15.0 * c * z * (3.0 * a2 - 4.0 * z2) * s_92;
    let d4 = 45.0 * c * (a2 * a2 - 12.0 * a2 * z2 + 8.0 * z2 * z2) * s_112;
    let rho2 = rho * rho;
    let b_z = b0 - rho2 * 0.25 * d2 + rho2 * rho2 / 64.0 * d4;
    let b_rho = -rho * 0.5 * d1 + rho * rho2 / 16.0 * d3;
    (b_rho, b_z)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn centre_of_loop() {
        // B = mu0 I / (2 a) at the centre.
        let (br, bz) = loop_field(0.01, 0.0, 0.0);
        assert!(br.abs() < 1e-20);
        assert!((bz - MU0 / 0.02).abs() < 1e-18);
    }

    #[test]
    fn series_and_exact_agree_where_they_meet() {
        for &(a, z) in &[
            (0.005f64, 0.02f64),
            (0.0195, 0.05),
            (0.012, 0.035),
            (0.01, -0.03),
        ] {
            let r = (a * a + z * z).sqrt();
            // Just inside and outside the switch, and well out where the exact form is clean.
            for &frac in &[0.9e-3, 1.1e-3, 2e-2] {
                let rho = frac * r;
                let (br_s, bz_s) = paraxial_field(a, rho, z);
                let (br_e, bz_e) = exact_field(a, rho, z);
                let tol_z = if frac < 1e-2 { 1e-11 } else { 1e-6 };
                assert!(
                    ((bz_s - bz_e) / bz_e).abs() < tol_z,
                    "Bz a={a} z={z} frac={frac}"
                );
                let tol_r = if frac < 1e-2 { 1e-8 } else { 1e-5 };
                assert!(
                    ((br_s - br_e) / br_e).abs() < tol_r,
                    "Brho a={a} z={z} frac={frac}: {br_s} vs {br_e}"
                );
            }
        }
    }

    #[test]
    fn far_field_is_a_dipole() {
        // On the axis far away, B -> mu0 m / (2 pi z^3) with m = pi a^2.
        let a = 0.001;
        let z = 1.0;
        let (_, bz) = loop_field(a, 0.0, z);
        let dipole = MU0 * a * a / (2.0 * z * z * z);
        assert!(((bz - dipole) / dipole).abs() < 1e-5);
    }
}
