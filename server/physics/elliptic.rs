//! Complete elliptic integrals of the first and second kind, K(m) and E(m), parameter m = k^2.
//!
//! Arithmetic–geometric mean (Abramowitz & Stegun 17.6): with a0 = 1, b0 = sqrt(1 - m),
//! c0 = sqrt(m) and a_{n+1} = (a_n + b_n)/2, b_{n+1} = sqrt(a_n b_n), c_{n+1} = (a_n - b_n)/2,
//! K = pi / (2 a_N) and E = K (1 - sum_n 2^(n-1) c_n^2). Quadratic convergence: five or six
//! rounds reach double precision for the m < 0.9 met in the reservoir.

use std::f64::consts::FRAC_PI_2;

/// (K(m), E(m)) for 0 <= m < 1.
pub fn complete_k_e(m: f64) -> (f64, f64) {
    debug_assert!((0.0..1.0).contains(&m), "elliptic parameter m = {m}");
    let mut a = 1.0;
    let mut b = (1.0 - m).sqrt();
    let mut sum = 0.5 * m; // 2^(0-1) c0^2
    let mut power = 0.5;
    for _ in 0..40 {
        let c = 0.5 * (a - b);
        power *= 2.0;
        sum += power * c * c;
        let a_next = 0.5 * (a + b);
        b = (a * b).sqrt();
        a = a_next;
        if c.abs() <= 1e-16 * a {
            break;
        }
    }
    let k = FRAC_PI_2 / a;
    (k, k * (1.0 - sum))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matches_tabulated_values() {
        // A&S table 17.1 / DLMF 19.2: K(0) = E(0) = pi/2, K(0.5) = 1.854074677301372,
        // E(0.5) = 1.350643881047675, K(0.9) = 2.578092113348173, E(0.9) = 1.104774732704073.
        let (k0, e0) = complete_k_e(0.0);
        assert!((k0 - FRAC_PI_2).abs() < 1e-15 && (e0 - FRAC_PI_2).abs() < 1e-15);
        let (k, e) = complete_k_e(0.5);
        assert!((k - 1.854_074_677_301_372).abs() < 1e-14, "{k}");
        assert!((e - 1.350_643_881_047_675).abs() < 1e-14, "{e}");
        let (k, e) = complete_k_e(0.9);
        assert!((k - 2.578_092_113_348_173).abs() < 1e-13, "{k}");
        assert!((e - 1.104_774_732_704_073).abs() < 1e-13, "{e}");
    }
}
