//! The rate schedule (issue 26, item 5) in an independent linear model of the hold loop: not
//! the controller's code nor the twin, but the loop's structure written out as a linear map
//! and its spectral radius computed. One axis:
//!
//! - plant: an overdamped bead, `p' = p + g * (the commands acting over the period)`, each
//!   command acting from `d` (the true delay) after its frame for one period (zero-order
//!   hold); `g` the plant's force over the model's;
//! - estimator: an alpha-beta filter with the model's timing (told delay `d_hat`), position
//!   gain `alpha`, drift gain `beta / T`; after a change of force the Kalman filter's
//!   gains are `alpha = beta = 1` (the force model's error is process noise on the drift and
//!   the position, `[[T^2, T], [T, 1]]`); scheduled, `beta` at the rate schedule's cap for
//!   that `alpha` (`drift_gain_cap_per_s`);
//! - look-ahead: the estimate carried across `d_hat` with the commands in flight and the
//!   drift (the Smith predictor of `LoopCore::estimate_when_acting`);
//! - hold: `u = kp e + ki int(e) - drift`, `e` the look-ahead's error.
//!
//! Stable when every eigenvalue of the one-frame map lies inside the unit circle: checked at
//! 10, 30 and 100 Hz (the harder twin's delay: one frame plus 5 ms), the delay told 0.7 to 1.3
//! of the truth and the force gain 0.6 to 1.4.

use microsteer::config::Config;
use microsteer::control::rate_schedule::{drift_gain_cap_per_s, gain_scale};
use nalgebra::DMatrix;

/// The part of [a0, a1] inside [b0, b1].
fn overlap(a0: f64, a1: f64, b0: f64, b1: f64) -> f64 {
    (a1.min(b1) - a0.max(b0)).max(0.0)
}

struct Loop {
    period_s: f64,
    delay_s: f64,
    told_delay_s: f64,
    force_gain: f64,
    kp: f64,
    ki: f64,
    alpha: f64,
    beta: f64,
}

impl Loop {
    /// The largest eigenvalue modulus of the one-frame map.
    fn spectral_radius(&self) -> f64 {
        self.eigenvalue_moduli().into_iter().fold(0.0, f64::max)
    }

    /// The eigenvalue moduli of the one-frame map, largest first. State at a frame, before its
    /// measurement: [p, p_hat (last frame's), w_hat, integral, u_{-1}, ..., u_{-n}].
    fn eigenvalue_moduli(&self) -> Vec<f64> {
        let t = self.period_s;
        let n = (self.delay_s.max(self.told_delay_s) / t).ceil() as usize + 2;
        let dim = 4 + n;
        // Command i (i < 0: sent i frames ago) acts over [i T + delay, (i + 1) T + delay].
        let acting = |i: isize, delay: f64, from: f64, to: f64| {
            overlap(i as f64 * t + delay, (i + 1) as f64 * t + delay, from, to)
        };
        let mut map = DMatrix::<f64>::zeros(dim, dim);
        for column in 0..dim {
            let mut x = vec![0.0; dim];
            x[column] = 1.0;
            let (p, p_hat, w_hat, integral) = (x[0], x[1], x[2], x[3]);
            let past = |i: isize| x[4 + (-i - 1) as usize];
            // The filter: predict the last period with the told timing, then correct.
            let mut predicted = p_hat + w_hat * t;
            for i in -(n as isize)..0 {
                predicted += past(i) * acting(i, self.told_delay_s, -t, 0.0);
            }
            let residual = p - predicted;
            let p_hat = predicted + self.alpha * residual;
            let w_hat = w_hat + self.beta * residual / t;
            // The look-ahead to when this frame's command acts.
            let mut ahead = p_hat + w_hat * self.told_delay_s;
            for i in -(n as isize)..0 {
                ahead += past(i) * acting(i, self.told_delay_s, 0.0, self.told_delay_s);
            }
            // The hold (target 0), the drift subtracted.
            let e = -ahead;
            let u = self.kp * e + self.ki * integral - w_hat;
            // The plant over the next period, with the true timing and gain.
            let mut p_next = p + self.force_gain * u * acting(0, self.delay_s, 0.0, t);
            for i in -(n as isize)..0 {
                p_next += self.force_gain * past(i) * acting(i, self.delay_s, 0.0, t);
            }
            let mut y = vec![0.0; dim];
            y[0] = p_next;
            y[1] = p_hat;
            y[2] = w_hat;
            y[3] = integral + e * t;
            y[4] = u;
            y[5..dim].copy_from_slice(&x[4..(dim - 1)]);
            for (row, value) in y.into_iter().enumerate() {
                map[(row, column)] = value;
            }
        }
        let mut moduli: Vec<f64> = map.complex_eigenvalues().iter().map(|z| z.norm()).collect();
        moduli.sort_by(|a, b| b.total_cmp(a));
        moduli
    }
}

/// The worst spectral radius over the grid, and where: (radius, rate, delay factor, gain).
fn worst(scheduled_drift: bool, alpha: f64) -> (f64, f64, f64, f64) {
    let config = Config::default();
    let follower = &config.control.follower;
    let drift_factor = config.estimator.drift_bandwidth_factor;
    let mut worst = (0.0, 0.0, 0.0, 0.0);
    for rate in [10.0, 30.0, 100.0] {
        let t = 1.0 / rate;
        let delay = t + 0.005;
        for told in [0.7, 0.85, 1.0, 1.15, 1.3] {
            let told_delay = delay * told;
            // The gains as the follower schedules them, from what the loop is told.
            let scale = gain_scale(
                follower.hold_gain_per_s,
                follower.delay_gain_factor,
                told_delay,
                t,
            );
            let beta = if scheduled_drift {
                (drift_gain_cap_per_s(drift_factor, told_delay, t, alpha) * t).min(1.0)
            } else {
                1.0
            };
            for gain in [0.6, 0.8, 1.0, 1.2, 1.4] {
                let radius = Loop {
                    period_s: t,
                    delay_s: delay,
                    told_delay_s: told_delay,
                    force_gain: gain,
                    kp: follower.hold_gain_per_s * scale,
                    ki: follower.hold_ki_per_s2 * scale * scale,
                    alpha,
                    beta,
                }
                .spectral_radius();
                if radius > worst.0 {
                    worst = (radius, rate, told, gain);
                }
            }
        }
    }
    worst
}

#[test]
fn the_linear_model_reproduces_a_known_loop() {
    // No delay, exact model, P only, the filter trusting the measurement and learning no
    // drift: p' = (1 - kp T) p, a pole at 1 - kp T = 0.5; the drift and the integral, neither
    // fed back, are free integrators (poles at 1); the rest (the filter's, the command
    // history) at 0.
    let moduli = Loop {
        period_s: 0.1,
        delay_s: 0.0,
        told_delay_s: 0.0,
        force_gain: 1.0,
        kp: 5.0,
        ki: 0.0,
        alpha: 1.0,
        beta: 0.0,
    }
    .eigenvalue_moduli();
    assert!(
        (moduli[0] - 1.0).abs() < 1e-9 && (moduli[1] - 1.0).abs() < 1e-9,
        "{moduli:?}"
    );
    assert!((moduli[2] - 0.5).abs() < 1e-9, "{moduli:?}");
    // (a repeated zero pole: computed to about sqrt(machine epsilon))
    assert!(moduli[3..].iter().all(|m| m.abs() < 1e-6), "{moduli:?}");
}

#[test]
fn the_scheduled_drift_keeps_the_hold_stable_at_every_rate_where_the_unscheduled_does_not() {
    for alpha in [0.05, 0.2, 0.5, 1.0] {
        let scheduled = worst(true, alpha);
        assert!(
            scheduled.0 < 1.0,
            "scheduled, alpha {alpha}: spectral radius {:.3} at {} Hz, delay x{}, gain x{}",
            scheduled.0,
            scheduled.1,
            scheduled.2,
            scheduled.3
        );
        let unscheduled = worst(false, alpha);
        assert!(
            unscheduled.0 > 1.0,
            "unscheduled, alpha {alpha}: {unscheduled:?} (the mechanism of issue 26 not reproduced)"
        );
    }
    // The unscheduled drift is unstable at each rate on its own, with the scheduled gains.
    let config = Config::default();
    for rate in [10.0, 30.0, 100.0] {
        let t: f64 = 1.0 / rate;
        let delay = t + 0.005;
        let scale = gain_scale(15.0, config.control.follower.delay_gain_factor, delay, t);
        let radius = |gain: f64, beta: f64| {
            Loop {
                period_s: t,
                delay_s: delay,
                told_delay_s: delay * 1.3,
                force_gain: gain,
                kp: 15.0 * scale,
                ki: 20.0 * scale * scale,
                alpha: 1.0,
                beta,
            }
            .spectral_radius()
        };
        let beta =
            drift_gain_cap_per_s(config.estimator.drift_bandwidth_factor, delay * 1.3, t, 1.0) * t;
        assert!(radius(1.4, 1.0) > 1.0, "{rate} Hz unscheduled");
        assert!(radius(1.4, beta) < 1.0, "{rate} Hz scheduled");
    }
}
