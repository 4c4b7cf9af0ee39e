//! [`KalmanEstimator`]: the bead's position and velocity with their uncertainty, from the
//! tracker's positions and the force the coils are known to apply.
//!
//! The thesis (Part II section II-D) found both its options, differentiating a moving average
//! and a Luenberger observer, too slow or too noisy, and proposes a Kalman filter as future
//! work. The model here:
//!
//! - The bead is overdamped (velocity time constant ~1 ms against a tick of 10-100 ms;
//!   PHYSICS.md): its velocity is the force-driven part `v_F = F / c` (Stokes drag c, thesis
//!   Part I eq. 5) plus whatever the force model does not explain, `w` (fluid drift, force
//!   model error). The known force enters as an input, so the estimate follows a change of
//!   force in the same tick instead of waiting for positions to show it.
//! - State per axis `[p, w]` (um, um/s): constant velocity for `w`, as an Ornstein–Uhlenbeck
//!   process with the drift's sigma and correlation time (`[estimator]`):
//!   `w' = phi w`, `phi = exp(-dt / tau_d)`, and
//!   `p' = p + v_F dt - (v_F - v_F,prev) tau_in (1 - exp(-dt / tau_in)) + tau_d (1 - phi) w`,
//!   where the middle term is the displacement lost while a changed force builds up through
//!   the input lag `tau_in` (bead velocity time constant plus the coils' L/R).
//! - Process noise: the drift's white-noise intensity `2 sigma^2 / tau_d` integrated over the
//!   step (`[[dt^3/3, dt^2/2], [dt^2/2, dt]]`), Brownian motion `2 D dt` on the position, and a
//!   change of force changing the force model's error by `b ~ eps |dv_F|` (eps =
//!   `estimator.force_uncertainty`) at the start of the step: `b^2 [[t^2, t], [t, 1]]` with t
//!   the part of the step it acts over.
//! - Measurement: the tracker's position with its own error estimate. Innovations beyond
//!   `estimator.outlier_gate_sigma` standard deviations are refused (a wrong detection never
//!   drags the estimate); after three refusals in a row the filter restarts at the measurement
//!   (the bead really is there).
//!
//! - Motion blur: with an exposure `e` (`estimator.exposure_s`) the tracker measures the middle
//!   of the smear, the mean position over the exposure, which ends at the frame's timestamp:
//!   `z = p - (v_F + w) e / 2` (the velocity taken as constant over the exposure). Taking it as
//!   `p` instead puts a lag of `v e / 2` (2 um at 400 um/s and 10 ms) into every innovation as
//!   the speed changes, against a gate of a few tenths of a micrometre. The lag comes from the
//!   force model, so the measurement's variance gains `(eps |lag|)^2`.
//!
//! - The drift's bandwidth is limited (issue 26, item 5): the hold subtracts `w`, so `w`
//!   closes a loop around the actuation delay, and after a change of force the optimal gain
//!   would learn the force model's error into `w` within one frame. The drift rows of the gain
//!   are capped so that the filter's drift is no faster than `w_max =
//!   estimator.drift_bandwidth_factor / (actuation_delay_s + T/2)` (T the time since the last
//!   measurement; the cap depends on the position gain of the same update,
//!   [`crate::control::rate_schedule::drift_gain_cap_per_s`]); what the drift may not take the
//!   position does, and the covariance is that of the gain applied (Joseph form, valid for
//!   any gain).
//!
//! Velocity out: `v_F + w`, with covariance `P_ww + (eps |v_F|)^2 I`.
//!
//! Pure: nalgebra only; imports nothing from tokio, axum, serialport or wgpu.

use nalgebra::{Matrix2, Matrix2x4, Matrix4, Matrix4x2, Vector2, Vector4};

use super::vision_config::EstimatorConfig;
use crate::physics::BeadModel;
use crate::physics::{CoilConfig, ParticleConfig, WaterConfig};

/// Position and velocity with their covariance, rig frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StateEstimate {
    pub position_um: Vector2<f64>,
    pub velocity_um_s: Vector2<f64>,
    /// [um^2]
    pub position_cov_um2: Matrix2<f64>,
    /// [um^2/s^2]
    pub velocity_cov_um2_s2: Matrix2<f64>,
    /// The part of the velocity the force does not explain (drift, model error) [um/s].
    pub unexplained_velocity_um_s: Vector2<f64>,
}

#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum EstimatorError {
    #[error("{what} must be finite{}, got {value}", if *.positive { " and positive" } else { "" })]
    BadInput {
        what: &'static str,
        value: f64,
        positive: bool,
    },
    #[error("measurement {distance_sigma:.1} standard deviations from the prediction (gate {gate_sigma}): refused")]
    Outlier {
        distance_sigma: f64,
        gate_sigma: f64,
    },
    #[error("observer poles {poles:?} cannot be placed: {reason}")]
    Poles {
        poles: [f64; 2],
        reason: &'static str,
    },
}

/// What an accepted measurement did.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Innovation {
    /// Measurement minus prediction [um].
    pub residual_um: Vector2<f64>,
    /// Its Mahalanobis distance [standard deviations].
    pub distance_sigma: f64,
    /// The filter restarted at this measurement.
    pub restarted: bool,
}

/// Refused measurements in a row after which the filter restarts at the measurement.
const RESTART_AFTER_OUTLIERS: u32 = 3;

#[derive(Clone)]
pub struct KalmanEstimator {
    drag_n_s_per_m: f64,
    /// Half the exposure: how far before the timestamp the measured smear's middle is [s].
    half_exposure_s: f64,
    /// How far the force alone moved the bead from the smear's middle to the timestamp, for
    /// the measurement being taken [um].
    exposure_lag_um: Vector2<f64>,
    input_lag_s: f64,
    diffusion_um2_s: f64,
    drift_sigma_um_s: f64,
    drift_correlation_s: f64,
    force_uncertainty: f64,
    outlier_gate_sigma: f64,
    /// `estimator.drift_bandwidth_factor` (0: the drift's gain is the optimal one).
    drift_bandwidth_factor: f64,
    /// The actuation delay the drift's loop closes through [s].
    actuation_delay_s: f64,
    /// Time predicted since the last measurement [s]: the frame interval of the next one.
    since_update_s: f64,
    /// [x_um, y_um, wx_um_s, wy_um_s]
    x: Vector4<f64>,
    p: Matrix4<f64>,
    /// F / c of the force acting now [um/s].
    force_velocity_um_s: Vector2<f64>,
    initialised: bool,
    outliers_in_row: u32,
    /// The identified force gain (issue 26): the bead moves `M F / c`, not `F / c`; `None`
    /// takes the model as it is.
    force_gain: Option<Matrix2<f64>>,
}

fn finite(what: &'static str, value: f64) -> Result<f64, EstimatorError> {
    if value.is_finite() {
        Ok(value)
    } else {
        Err(EstimatorError::BadInput {
            what,
            value,
            positive: false,
        })
    }
}

fn positive(what: &'static str, value: f64) -> Result<f64, EstimatorError> {
    if value.is_finite() && value > 0.0 {
        Ok(value)
    } else {
        Err(EstimatorError::BadInput {
            what,
            value,
            positive: true,
        })
    }
}

impl KalmanEstimator {
    /// A filter for `bead` (drag, Brownian motion); `input_lag_s` is how long a changed force
    /// takes to act (bead velocity time constant plus coil L/R).
    pub fn new(config: &EstimatorConfig, bead: &BeadModel, input_lag_s: f64) -> Self {
        KalmanEstimator {
            drag_n_s_per_m: bead.drag_n_s_per_m,
            half_exposure_s: if config.exposure_s.is_finite() {
                0.5 * config.exposure_s.max(0.0)
            } else {
                0.0
            },
            input_lag_s: if input_lag_s.is_finite() {
                input_lag_s.max(0.0)
            } else {
                0.0
            },
            exposure_lag_um: Vector2::zeros(),
            diffusion_um2_s: bead.diffusion_m2_per_s() * 1e12,
            drift_sigma_um_s: config.drift_sigma_um_s,
            drift_correlation_s: config.drift_correlation_s,
            force_uncertainty: config.force_uncertainty,
            outlier_gate_sigma: config.outlier_gate_sigma,
            drift_bandwidth_factor: config.drift_bandwidth_factor,
            actuation_delay_s: config.actuation_delay_s,
            since_update_s: 0.0,
            x: Vector4::zeros(),
            p: Matrix4::identity(),
            force_velocity_um_s: Vector2::zeros(),
            initialised: false,
            outliers_in_row: 0,
            force_gain: None,
        }
    }

    /// The configured bead and rig.
    pub fn for_rig(
        estimator: &EstimatorConfig,
        particle: &ParticleConfig,
        water: &WaterConfig,
        coils: &CoilConfig,
    ) -> Self {
        let bead = BeadModel::new(particle, water, particle.diameter_um);
        let lag = bead.velocity_time_constant_s() + coils.time_constant_s();
        Self::new(estimator, &bead, lag)
    }

    /// Predict with the identified force gain `M` (the bead's velocity over the model's), or
    /// with the model as it is (`None`).
    pub fn set_force_gain(&mut self, gain: Option<Matrix2<f64>>) {
        self.force_gain = gain;
    }

    /// The velocity a force gives the bead, through the identified gain when there is one
    /// [um/s].
    fn force_velocity(&self, force_n: Vector2<f64>) -> Vector2<f64> {
        let v = force_n / self.drag_n_s_per_m * 1e6;
        match self.force_gain {
            None => v,
            Some(m) => m * v,
        }
    }

    /// How long a changed force takes to act (bead velocity time constant plus coil L/R) [s].
    pub fn input_lag_s(&self) -> f64 {
        self.input_lag_s
    }

    /// The model's Stokes drag of the bead [N s/m].
    pub fn drag_n_s_per_m(&self) -> f64 {
        self.drag_n_s_per_m
    }

    pub fn is_initialised(&self) -> bool {
        self.initialised
    }

    /// Forget everything; the next measurement starts the filter.
    pub fn reset(&mut self) {
        self.initialised = false;
        self.outliers_in_row = 0;
    }

    /// Start at a measurement; `exposure_lag_um` is this measurement's, set by the caller.
    fn start(&mut self, z_um: Vector2<f64>, sigma_um: f64) {
        let w_sigma =
            self.drift_sigma_um_s + self.force_uncertainty * self.force_velocity_um_s.norm();
        let p = z_um + self.exposure_lag_um;
        self.x = Vector4::new(p.x, p.y, 0.0, 0.0);
        self.p = Matrix4::from_diagonal(&Vector4::new(
            sigma_um * sigma_um,
            sigma_um * sigma_um,
            w_sigma * w_sigma,
            w_sigma * w_sigma,
        ));
        self.initialised = true;
        self.outliers_in_row = 0;
        self.since_update_s = 0.0;
    }

    /// Advance by `dt_s` with `force_n` [N] acting from now on (rig frame).
    pub fn predict(&mut self, force_n: Vector2<f64>, dt_s: f64) -> Result<(), EstimatorError> {
        finite("force x [N]", force_n.x)?;
        finite("force y [N]", force_n.y)?;
        let dt = positive("dt_s", dt_s)?;
        let v_f = self.force_velocity(force_n);
        let dv = v_f - self.force_velocity_um_s;
        self.force_velocity_um_s = v_f;
        if !self.initialised {
            return Ok(());
        }
        self.since_update_s += dt;
        let (f, q, u) = self.transition(dt, dv, v_f);
        self.x = f * self.x + u;
        self.p = f * self.p * f.transpose() + q;
        Ok(())
    }

    /// Transition matrix, process noise and input displacement for one step.
    fn transition(
        &self,
        dt: f64,
        dv: Vector2<f64>,
        v_f: Vector2<f64>,
    ) -> (Matrix4<f64>, Matrix4<f64>, Vector4<f64>) {
        let tau_d = self.drift_correlation_s;
        let phi = (-dt / tau_d).exp();
        let a = tau_d * (1.0 - phi);
        let mut f = Matrix4::identity();
        f[(0, 2)] = a;
        f[(1, 3)] = a;
        f[(2, 2)] = phi;
        f[(3, 3)] = phi;
        let lag = if self.input_lag_s > 0.0 {
            self.input_lag_s * (1.0 - (-dt / self.input_lag_s).exp())
        } else {
            0.0
        };
        let shift = v_f * dt - dv * lag;
        let qc = 2.0 * self.drift_sigma_um_s.powi(2) / tau_d;
        // A change of force changes the force model's error by up to eps |dv_F| at the start
        // of the step: it moves w and, over the rest of the step, the position.
        let bias2 = (self.force_uncertainty * dv.norm()).powi(2);
        let acting = (dt - lag).max(0.0);
        let q_pp =
            qc * dt.powi(3) / 3.0 + 2.0 * self.diffusion_um2_s * dt + bias2 * acting * acting;
        let q_pw = qc * dt * dt / 2.0 + bias2 * acting;
        let q_ww = qc * dt + bias2;
        let mut q = Matrix4::zeros();
        for k in 0..2 {
            q[(k, k)] = q_pp;
            q[(k, k + 2)] = q_pw;
            q[(k + 2, k)] = q_pw;
            q[(k + 2, k + 2)] = q_ww;
        }
        (f, q, Vector4::new(shift.x, shift.y, 0.0, 0.0))
    }

    /// Correct with a measured position [um] of standard error `sigma_um` per axis.
    pub fn update(
        &mut self,
        z_um: Vector2<f64>,
        sigma_um: f64,
    ) -> Result<Innovation, EstimatorError> {
        self.exposure_lag_um = self.force_velocity_um_s * self.half_exposure_s;
        self.correct(z_um, sigma_um)
    }

    /// [`Self::update`] with the forces that acted during the exposure, oldest first:
    /// (force [N], duration [s]) covering the exposure up to the timestamp. The smear's
    /// middle then lags by the exact mean of the force-driven travel, also when the force
    /// changed during the exposure (a start or a stop).
    pub fn update_exposed(
        &mut self,
        z_um: Vector2<f64>,
        sigma_um: f64,
        exposure_forces: &[(Vector2<f64>, f64)],
    ) -> Result<Innovation, EstimatorError> {
        let e = 2.0 * self.half_exposure_s;
        let covered: f64 = exposure_forces.iter().map(|p| p.1).sum();
        if e <= 0.0 || (covered - e).abs() > 1e-6 * e.max(1e-3) {
            return self.update(z_um, sigma_um);
        }
        // Mean over the exposure of the travel from then to its end:
        // (1/e) int v(u) (u - t0) du from t0 = the opening, where the bead's velocity follows
        // each piece's force through the input lag, v = v_F + (v_start - v_F) exp(-t / tau),
        // starting at the first piece's force velocity (midpoint rule, 16 parts a piece).
        let to_velocity = |f: Vector2<f64>| self.force_velocity(f);
        let tau = self.input_lag_s;
        let mut v = to_velocity(exposure_forces[0].0);
        let mut lag = Vector2::zeros();
        let mut a = 0.0;
        for &(force_n, dt) in exposure_forces {
            let v_f = to_velocity(force_n);
            let parts = 16;
            let h = dt / parts as f64;
            let decay = |t: f64| if tau > 0.0 { (-t / tau).exp() } else { 0.0 };
            for k in 0..parts {
                let t = (k as f64 + 0.5) * h;
                lag += (v_f + (v - v_f) * decay(t)) * (a + t) * h / e;
            }
            v = v_f + (v - v_f) * decay(dt);
            a += dt;
        }
        self.exposure_lag_um = lag;
        self.correct(z_um, sigma_um)
    }

    fn correct(&mut self, z_um: Vector2<f64>, sigma_um: f64) -> Result<Innovation, EstimatorError> {
        finite("measured x [um]", z_um.x)?;
        finite("measured y [um]", z_um.y)?;
        let sigma = positive("measurement sigma [um]", sigma_um)?;
        if !self.initialised {
            self.start(z_um, sigma);
            return Ok(Innovation {
                residual_um: Vector2::zeros(),
                distance_sigma: 0.0,
                restarted: true,
            });
        }
        // The smear's middle: half an exposure back along the velocity.
        let back = self.half_exposure_s;
        let h = Matrix2x4::new(1.0, 0.0, -back, 0.0, 0.0, 1.0, 0.0, -back);
        // The smear's lag is computed from the force model, uncertain by eps: so is the lag.
        let lag_sigma = self.force_uncertainty * self.exposure_lag_um.norm();
        let r = Matrix2::identity() * (sigma * sigma + lag_sigma * lag_sigma);
        let predicted = h * self.x - self.exposure_lag_um;
        let residual = z_um - predicted;
        let s = h * self.p * h.transpose() + r;
        let s_inv = s.try_inverse().ok_or(EstimatorError::BadInput {
            what: "innovation covariance",
            value: s.determinant(),
            positive: true,
        })?;
        let distance_sigma = (residual.transpose() * s_inv * residual)[(0, 0)]
            .max(0.0)
            .sqrt();
        if distance_sigma > self.outlier_gate_sigma {
            self.outliers_in_row += 1;
            if self.outliers_in_row >= RESTART_AFTER_OUTLIERS {
                self.start(z_um, sigma);
                return Ok(Innovation {
                    residual_um: residual,
                    distance_sigma,
                    restarted: true,
                });
            }
            return Err(EstimatorError::Outlier {
                distance_sigma,
                gate_sigma: self.outlier_gate_sigma,
            });
        }
        self.outliers_in_row = 0;
        let mut k: Matrix4x2<f64> = self.p * h.transpose() * s_inv;
        self.limit_drift_gain(&mut k);
        self.since_update_s = 0.0;
        self.x += k * residual;
        // Joseph form: stays symmetric and positive.
        let i_kh = Matrix4::identity() - k * h;
        self.p = i_kh * self.p * i_kh.transpose() + k * r * k.transpose();
        Ok(Innovation {
            residual_um: residual,
            distance_sigma,
            restarted: false,
        })
    }

    /// Scale the drift rows of the gain `k` down to the rate schedule's cap (module doc).
    fn limit_drift_gain(&self, k: &mut Matrix4x2<f64>) {
        let position_rows: Matrix2<f64> = k.fixed_view::<2, 2>(0, 0).into_owned();
        // The weaker axis's position gain: the smaller alpha gives the lower cap.
        let alpha = position_rows.singular_values().min();
        let cap = crate::control::rate_schedule::drift_gain_cap_per_s(
            self.drift_bandwidth_factor,
            self.actuation_delay_s,
            self.since_update_s,
            alpha,
        );
        if !cap.is_finite() {
            return;
        }
        let drift_rows: Matrix2<f64> = k.fixed_view::<2, 2>(2, 0).into_owned();
        let largest = drift_rows.singular_values().max();
        if largest > cap {
            let scaled = drift_rows * (cap / largest);
            k.fixed_view_mut::<2, 2>(2, 0).copy_from(&scaled);
        }
    }

    /// The estimate now, once a measurement has started the filter.
    pub fn estimate(&self) -> Option<StateEstimate> {
        if !self.initialised {
            return None;
        }
        let w = Vector2::new(self.x[2], self.x[3]);
        let model = (self.force_uncertainty * self.force_velocity_um_s.norm()).powi(2);
        Some(StateEstimate {
            position_um: Vector2::new(self.x[0], self.x[1]),
            velocity_um_s: self.force_velocity_um_s + w,
            position_cov_um2: self.p.fixed_view::<2, 2>(0, 0).into_owned(),
            velocity_cov_um2_s2: self.p.fixed_view::<2, 2>(2, 2).into_owned()
                + Matrix2::identity() * model,
            unexplained_velocity_um_s: w,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn default_estimator() -> KalmanEstimator {
        KalmanEstimator::for_rig(
            &EstimatorConfig::default(),
            &ParticleConfig::default(),
            &WaterConfig::default(),
            &CoilConfig::default(),
        )
    }

    #[test]
    fn follows_a_known_force_at_once_and_learns_a_drift() {
        let mut kf = default_estimator();
        let c = kf.drag_n_s_per_m;
        let dt = 1.0 / 30.0;
        // Force worth 100 um/s along x, plus a 10 um/s drift along y the model does not know.
        let force = Vector2::new(100e-6 * c, 0.0);
        let mut p = Vector2::new(0.0, 0.0);
        kf.update(p, 0.05).unwrap();
        for _ in 0..300 {
            kf.predict(force, dt).unwrap();
            p += Vector2::new(100.0, 10.0) * dt;
            kf.update(p, 0.05).unwrap();
        }
        let e = kf.estimate().unwrap();
        assert!(
            (e.velocity_um_s - Vector2::new(100.0, 10.0)).norm() < 0.5,
            "{e:?}"
        );
        assert!(e.velocity_cov_um2_s2[(0, 0)] > 0.0);
    }

    /// One frame at 30 Hz after a step of force into a plant 40 % stronger than the model: how
    /// far the drift moved, over the residual [1/s].
    fn drift_gain_after_a_force_step(drift_bandwidth_factor: f64) -> (f64, f64) {
        let config = EstimatorConfig {
            drift_bandwidth_factor,
            actuation_delay_s: 0.038,
            ..EstimatorConfig::default()
        };
        let mut kf = KalmanEstimator::for_rig(
            &config,
            &ParticleConfig::default(),
            &WaterConfig::default(),
            &CoilConfig::default(),
        );
        let dt = 1.0 / 30.0;
        kf.update(Vector2::zeros(), 0.05).unwrap();
        for _ in 0..60 {
            kf.predict(Vector2::zeros(), dt).unwrap();
            kf.update(Vector2::zeros(), 0.05).unwrap();
        }
        let force = Vector2::new(200e-6 * kf.drag_n_s_per_m, 0.0);
        let before = kf.estimate().unwrap().unexplained_velocity_um_s;
        kf.predict(force, dt).unwrap();
        let innovation = kf
            .update(Vector2::new(1.4 * 200.0 * dt, 0.0), 0.05)
            .unwrap();
        let after = kf.estimate().unwrap().unexplained_velocity_um_s;
        let gain = (after - before).norm() / innovation.residual_um.norm();
        // The cap for a filter that trusts the measurement (alpha = 1), the largest there is.
        let cap = crate::control::rate_schedule::drift_gain_cap_per_s(
            drift_bandwidth_factor,
            0.038,
            dt,
            1.0,
        );
        (gain, cap)
    }

    #[test]
    fn a_force_step_moves_the_drift_no_faster_than_the_rate_schedule_allows() {
        // Unlimited: the force model's error is learnt into the drift within the frame (a gain
        // near 1 / T = 30 /s).
        let (free, _) = drift_gain_after_a_force_step(0.0);
        assert!(free > 15.0, "{free}");
        // Limited: after the force step the filter trusts the measurement (alpha near 1), so
        // the drift's gain is at most w_max = 0.25 / (38 ms + T/2) = 4.6 /s.
        let (limited, cap) = drift_gain_after_a_force_step(0.25);
        assert!((cap - 0.25 / (0.038 + 0.5 / 30.0)).abs() < 1e-9);
        assert!(limited <= cap * (1.0 + 1e-9), "{limited} > {cap}");
        assert!(
            limited > 0.5 * cap,
            "{limited}: the cap is reached, not undercut"
        );
    }

    #[test]
    fn refuses_bad_input_and_outliers() {
        let mut kf = default_estimator();
        assert!(kf.predict(Vector2::new(f64::NAN, 0.0), 0.1).is_err());
        assert!(kf.predict(Vector2::zeros(), 0.0).is_err());
        assert!(kf.update(Vector2::zeros(), -1.0).is_err());
        kf.update(Vector2::zeros(), 0.05).unwrap();
        for _ in 0..20 {
            kf.predict(Vector2::zeros(), 0.033).unwrap();
            kf.update(Vector2::zeros(), 0.05).unwrap();
        }
        assert!(matches!(
            kf.update(Vector2::new(500.0, 0.0), 0.05),
            Err(EstimatorError::Outlier { .. })
        ));
        assert_eq!(kf.estimate().unwrap().position_um, Vector2::zeros());
    }
}
