//! The rate schedule (issue 26, item 5): how fast the hold's gains and the estimator's drift
//! may be, given the loop's period and the actuation delay, so that control holds at 10, 30 and
//! 100 Hz alike and with the force gain and the delay wrong by tens of percent.
//!
//! ## Why
//! The bead is overdamped: a velocity command `u` moves it `g u` (g: the plant's force over the
//! model's, 0.6..1.4 on a rig nobody has identified), acting `d` after the frame it answers
//! (the actuation delay) and held for a period `T` (zero-order hold: on average another `T/2`
//! late). Around that plant run two loops in parallel, both closed through the same delay:
//!
//! - the **position loop**, `u = kp e + ki int(e)`;
//! - the **drift loop**: the estimator's drift `w` is whatever velocity the force model does not
//!   explain, and the hold subtracts it. A gain or timing error makes the measured velocity
//!   differ from the model's by about `(g - 1) u`; the filter puts that into `w` and the hold
//!   cancels it, a loop of gain about 1 with the filter's bandwidth as its crossover. After a
//!   change of force the filter's drift gain per frame is about 1 (the force model's error is
//!   process noise on `w`, `KalmanEstimator`), so this loop has a crossover near `1 / T` and
//!   the look-ahead extrapolates it across the delay: at 10 Hz a 15 % gain error drives a
//!   period-two limit cycle, at 30 Hz an over-estimated delay diverges (issue 26, "What was
//!   found").
//!
//! ## The bound
//! An integrator `g / s` behind a delay `T_eff = d + T/2` (the delay and half a period of the
//! zero-order hold) with loop crossover `w_c` has the phase margin `pi/2 - w_c T_eff` (the
//! integrator's -90 deg and the delay's `-w T_eff`; Åström & Murray, *Feedback Systems*,
//! ch. 10, the margin of a delayed integrator). The two loops add at the plant, so their
//! crossovers add: `g_max (kp + w_drift) T_eff <= pi/2 - PM`. With
//!
//! - `kp <= c_p / T_eff` (`control.follower.delay_gain_factor`, default 0.75) and
//! - `w_drift <= c_w / T_eff` (`estimator.drift_bandwidth_factor`, default 0.25: the drift's
//!   bandwidth a quarter of `1 / (2 pi T_eff)` [Hz]),
//!
//! and `g_max = 1.4`, the margin is `90 deg - 1.4 x 1.0 rad = 9.8 deg` even if the look-ahead
//! compensated nothing of the delay; it compensates the delay it is told, so what is left is
//! the error of the told delay and of the gain (the independent linear model of the loop in
//! `tests/rate_schedule.rs` checks the spectral radius over 10..100 Hz, the delay told
//! 0.7..1.3x and the gain 0.6..1.4x). Unscheduled, the drift loop alone has `w_drift ~ 1 / T`
//! after a change of force, so `w_drift T_eff >= 1.5`: no margin at any rate.
//!
//! The integral gain is scaled with the square of the proportional one (the PI zero `ki / kp`
//! keeps its place relative to the crossover, and with it the damping).
//!
//! ## The drift filter's bandwidth
//! The Kalman filter's gains per frame are those of an alpha-beta filter: `alpha` on the
//! position, `beta / T` on the drift. Its drift follows a step of unexplained velocity through
//! `beta / T^2 / (s^2 + (alpha / T) s + beta / T^2)` (small gains; Bar-Shalom, Li & Kirubarajan,
//! *Estimation with Applications to Tracking and Navigation*, sec. 6.5): overdamped
//! (`alpha^2 >= 4 beta`) its bandwidth is the slow pole `beta / (alpha T)`, underdamped the
//! natural frequency `sqrt(beta) / T`; at `alpha = 1` the discrete pole is `1 - beta`,
//! bandwidth `beta / T`. So the drift is no faster than `w_max` when
//! `beta <= max((w_max T)^2, min(alpha w_max T, alpha^2 / 4))`, the cap applied
//! ([`drift_gain_cap_per_s`], in 1/s: divided by `T`).
//!
//! The delay is the identified one when there is one (issue 26, item 2), else
//! `estimator.actuation_delay_s`. A factor of 0 turns its part of the schedule off (the thesis
//! baselines, which had none).
//!
//! Pure: plain arithmetic.

/// The delay the loops close through: the actuation delay plus half a loop period (the
/// zero-order hold) [s].
pub fn effective_delay_s(actuation_delay_s: f64, period_s: f64) -> f64 {
    actuation_delay_s.max(0.0) + 0.5 * period_s.max(0.0)
}

/// The largest bandwidth the estimator's drift may have: `factor / T_eff` [rad/s]; infinite
/// when the factor is 0 (off) or the delay is unknown (not finite or 0).
pub fn drift_bandwidth_limit_rad_s(factor: f64, actuation_delay_s: f64, period_s: f64) -> f64 {
    let t_eff = effective_delay_s(actuation_delay_s, period_s);
    if factor > 0.0 && t_eff.is_finite() && t_eff > 0.0 {
        factor / t_eff
    } else {
        f64::INFINITY
    }
}

/// The largest Kalman gain from a position residual to the drift for a frame of `period_s`
/// whose position gain is `position_gain` (alpha, 0..1): `beta_max / T` with `beta_max =
/// max((w_max T)^2, min(alpha w_max T, alpha^2 / 4))` [1/s] (module doc); infinite when off.
pub fn drift_gain_cap_per_s(
    factor: f64,
    actuation_delay_s: f64,
    period_s: f64,
    position_gain: f64,
) -> f64 {
    let w_max = drift_bandwidth_limit_rad_s(factor, actuation_delay_s, period_s);
    if !w_max.is_finite() || period_s.is_nan() || period_s <= 0.0 {
        return f64::INFINITY;
    }
    let wt = w_max * period_s;
    let alpha = position_gain.clamp(0.0, 1.0);
    let beta = (wt * wt).max((alpha * wt).min(alpha * alpha / 4.0));
    beta / period_s
}

/// By how much the position gains are scaled down: `min(1, factor / (kp T_eff))`; 1 when off.
/// Multiply a proportional gain by it, an integral gain by its square.
pub fn gain_scale(kp_per_s: f64, factor: f64, actuation_delay_s: f64, period_s: f64) -> f64 {
    let t_eff = effective_delay_s(actuation_delay_s, period_s);
    if factor > 0.0 && kp_per_s > 0.0 && t_eff.is_finite() && t_eff > 0.0 {
        (factor / (kp_per_s * t_eff)).min(1.0)
    } else {
        1.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The harder twin's delay at a rate: one frame plus 5 ms.
    fn harder_delay(rate_hz: f64) -> f64 {
        1.0 / rate_hz + 0.005
    }

    #[test]
    fn the_schedule_meets_the_phase_margin_bound_at_every_rate() {
        // Closed form: g_max (kp + w_drift) (d + T/2) <= pi/2 - PM with g_max = 1.4 and
        // PM = 9.8 deg (90 deg - 1.4 rad), for the defaults 0.75 and 0.25.
        let g_max = 1.4;
        let pm = std::f64::consts::FRAC_PI_2 - 1.4 * 1.0;
        assert!((pm.to_degrees() - 9.79).abs() < 0.01);
        for rate in [10.0, 30.0, 100.0] {
            let t = 1.0 / rate;
            let d = harder_delay(rate);
            let t_eff = d + t / 2.0;
            assert!((effective_delay_s(d, t) - t_eff).abs() < 1e-15);
            let w = drift_bandwidth_limit_rad_s(0.25, d, t);
            assert!((w - 0.25 / t_eff).abs() < 1e-12);
            let kp = 15.0 * gain_scale(15.0, 0.75, d, t);
            assert!(kp <= 0.75 / t_eff + 1e-12 && kp <= 15.0);
            assert!(
                g_max * (kp + w) * t_eff <= std::f64::consts::FRAC_PI_2 - pm + 1e-12,
                "{rate} Hz: kp {kp}, w {w}"
            );
            // The drift alone is well below 1 / (2 pi T_eff) Hz: a quarter of it.
            let hz = w / (2.0 * std::f64::consts::PI);
            assert!(hz <= 0.25 / (2.0 * std::f64::consts::PI * t_eff) * (1.0 + 1e-12));
            // The gain cap: the alpha-beta filter's drift bandwidth (underdamped: sqrt(beta) / T,
            // overdamped: beta / (alpha T), alpha = 1: -ln(1 - beta) / T) at most w, within
            // the first order in w T for the last.
            for alpha in [0.0, 0.05, 0.1, 0.2, 0.5, 1.0] {
                let beta = drift_gain_cap_per_s(0.25, d, t, alpha) * t;
                assert!(beta > 0.0 && beta < 1.0, "{beta}");
                let bandwidth = if alpha >= 1.0 {
                    -(1.0 - beta).ln() / t
                } else if alpha * alpha >= 4.0 * beta {
                    beta / (alpha * t)
                } else {
                    beta.sqrt() / t
                };
                assert!(
                    bandwidth <= w * (1.0 + w * t),
                    "{rate} Hz, alpha {alpha}: {bandwidth} > {w}"
                );
            }
            // Trusting the measurement (alpha = 1), beta = w T; learning nothing from it
            // (alpha = 0), beta = (w T)^2.
            assert!((drift_gain_cap_per_s(0.25, d, t, 1.0) - w).abs() < 1e-9);
            assert!((drift_gain_cap_per_s(0.25, d, t, 0.0) - w * w * t).abs() < 1e-9);
        }
        // 10 Hz, the harder twin: T_eff = 0.155 s, kp = 0.75 / 0.155 = 4.84 /s, w = 1.61 rad/s.
        let (d, t) = (harder_delay(10.0), 0.1);
        assert!((15.0 * gain_scale(15.0, 0.75, d, t) - 0.75 / 0.155).abs() < 1e-9);
        // 100 Hz: T_eff = 0.02 s allows 37.5 /s, so 15 /s stays.
        assert_eq!(gain_scale(15.0, 0.75, harder_delay(100.0), 0.01), 1.0);
    }

    #[test]
    fn a_factor_of_zero_turns_the_schedule_off() {
        assert_eq!(drift_bandwidth_limit_rad_s(0.0, 0.04, 0.033), f64::INFINITY);
        assert_eq!(drift_gain_cap_per_s(0.0, 0.04, 0.033, 1.0), f64::INFINITY);
        assert_eq!(gain_scale(15.0, 0.0, 0.04, 0.033), 1.0);
        // No delay and no period: nothing to bound.
        assert_eq!(drift_bandwidth_limit_rad_s(0.25, 0.0, 0.0), f64::INFINITY);
    }
}
