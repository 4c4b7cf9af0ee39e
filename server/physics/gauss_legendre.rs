//! Gauss–Legendre quadrature nodes and weights on [-1, 1].
//!
//! Newton's method on the Legendre polynomial P_n, evaluated by its three-term recurrence
//! (n P_n = (2n-1) x P_{n-1} - (n-1) P_{n-2}), started from x = cos(pi (i - 1/4) / (n + 1/2));
//! weight 2 / ((1 - x^2) P_n'(x)^2). Exact for polynomials of degree 2n - 1.

use std::f64::consts::PI;

/// `n` nodes in increasing order and their weights (summing to 2).
pub fn nodes_and_weights(n: usize) -> Vec<(f64, f64)> {
    assert!(n >= 1, "Gauss–Legendre needs at least one node");
    let mut out = Vec::with_capacity(n);
    for i in 0..n {
        let mut x = (PI * (i as f64 + 0.75) / (n as f64 + 0.5)).cos();
        let mut derivative = 1.0;
        for _ in 0..100 {
            let (p, dp) = legendre_and_derivative(n, x);
            derivative = dp;
            let step = p / dp;
            x -= step;
            if step.abs() < 1e-16 {
                break;
            }
        }
        let (_, dp) = legendre_and_derivative(n, x);
        if dp.is_finite() {
            derivative = dp;
        }
        out.push((x, 2.0 / ((1.0 - x * x) * derivative * derivative)));
    }
    out.reverse();
    out
}

/// (P_n(x), P_n'(x)).
fn legendre_and_derivative(n: usize, x: f64) -> (f64, f64) {
    let (mut p_prev, mut p) = (1.0, x);
    if n == 0 {
        return (1.0, 0.0);
    }
    for k in 2..=n {
        let kf = k as f64;
        let p_next = ((2.0 * kf - 1.0) * x * p - (kf - 1.0) * p_prev) / kf;
        p_prev = p;
        p = p_next;
    }
    let dp = n as f64 * (x * p - p_prev) / (x * x - 1.0);
    (p, dp)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn integrates_polynomials_exactly() {
        for n in 1..=16 {
            let rule = nodes_and_weights(n);
            let total: f64 = rule.iter().map(|(_, w)| w).sum();
            assert!(
                (total - 2.0).abs() < 1e-13,
                "n = {n}: weights sum to {total}"
            );
            // x^(2n-2) integrates to 2 / (2n - 1).
            let deg = 2 * n - 2;
            let integral: f64 = rule.iter().map(|(x, w)| w * x.powi(deg as i32)).sum();
            assert!(
                (integral - 2.0 / (deg as f64 + 1.0)).abs() < 1e-13,
                "n = {n}: {integral}"
            );
        }
    }

    #[test]
    fn three_point_rule() {
        let r = nodes_and_weights(3);
        assert!((r[0].0 + (0.6f64).sqrt()).abs() < 1e-15);
        assert!(r[1].0.abs() < 1e-15);
        assert!((r[1].1 - 8.0 / 9.0).abs() < 1e-15);
    }
}
