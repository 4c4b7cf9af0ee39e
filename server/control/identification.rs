//! Online force-gain identification (issue 26, item 1): how much faster or slower the bead
//! really moves than the force model says, found from the bead's own motion.
//!
//! Every controller figure assumes the model's force constant (alpha, the bead's size, the
//! field map); a lab knows them to tens of percent. The bead is overdamped (PHYSICS.md), so over
//! one frame interval its displacement is the displacement the model predicts from the force
//! that acted, times the true gain, plus the water's drift:
//!
//! `y_k = M d_k + b dt_k + e_k`
//!
//! - `y_k` the measured displacement between two consecutive tracker positions [um];
//! - `d_k` the model's displacement, `integral of F(t) / c dt` over the same interval *as the
//!   bead saw it*: the forces from the [`crate::vision::ForceSchedule`] (each acting from its
//!   actuation delay on), the interval shifted back by half the exposure (the tracker measures
//!   the smear's middle) and by the input lag (coil L/R and the bead's velocity time constant,
//!   which for a first-order lag is a delay in the integral) [um];
//! - `M` the gain: a scalar `g` (`M = g I`) and, separately, a full 2x2 (a per-coil or tilted
//!   field turns the force as well as scaling it); `b` the drift [um/s]; `e_k` the tracker's
//!   noise on both positions.
//!
//! Recursive least squares in covariance form with exponential forgetting (Ljung, *System
//! Identification*, 2nd ed., section 11.2, eq. 11.65), with three guards:
//!
//! - **Excitation**: a sample moves the gain only when the model's speed over it,
//!   `|d_k| / dt_k`, is at least `min_speed_um_s`; otherwise only the drift is updated from it
//!   (a held bead says a lot about the drift and nothing about the gain), and nothing is
//!   forgotten, so the covariance cannot wind up while the bead is still.
//! - **Drift**: `b` is a random walk with the drift's intensity `2 sigma^2 / tau` (the
//!   Ornstein-Uhlenbeck process the estimator is told of, `[estimator]`), so a slowly changing
//!   drift is followed rather than read as gain.
//! - **Bounds**: the gain stays within `[min_gain, max_gain]` (the off-diagonals within
//!   `max_cross`), and its variance never exceeds the prior's.
//!
//! The prior is the steered bead's measured diameter: the refined tracker fits its edge, and a
//! bead of diameter `D` against the model's `D0` moves `(D / D0)^2` as fast (force ~ volume,
//! Stokes drag ~ diameter; thesis Part I eq. 2, 5).
//!
//! Pure: nalgebra only; no clock, no I/O.

use nalgebra::{Matrix2, SMatrix, SVector, Vector2};
use serde::{Deserialize, Serialize};

use crate::params::{in_range, positive, ParamError};

/// `[identification]`: which parts run and are applied, and the estimator's settings.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct IdentificationConfig {
    /// Identify the force gain at all (off: the model is taken as it is, as before issue 26).
    pub enabled: bool,
    /// Identify the 2x2 correction too, and allocate through it instead of the scalar once it
    /// is determined (see `direction_max_sigma`).
    pub direction_correction: bool,
    /// The 2x2 is applied only once the standard deviation of each of its terms is at most
    /// this, relative to the gain: a bead that has moved along one line only has not told the
    /// other direction, and a guessed 2x2 turns every force.
    pub direction_max_sigma: f64,
    /// The allocation asks for the demanded force divided by the identified gain.
    pub apply_to_allocation: bool,
    /// The state estimator predicts the bead's motion with the identified gain.
    pub apply_to_estimator: bool,
    /// The follower's reach and speed caps, the force-authority map's speeds and the time
    /// objective's predictions are scaled by the identified gain.
    pub apply_to_speeds: bool,
    /// Start from the steered bead's measured diameter (refined tracker), not from 1.
    pub diameter_prior: bool,
    /// Detections averaged for that diameter.
    pub diameter_samples: u32,
    /// Memory of the least squares while the bead moves: forgetting factor exp(-dt / this) [s].
    pub forgetting_s: f64,
    /// Prior standard deviation of the gain, relative to the prior.
    pub prior_sigma: f64,
    /// Prior standard deviation of the 2x2's off-diagonal terms.
    pub cross_sigma: f64,
    /// Least and greatest gain accepted.
    pub min_gain: f64,
    pub max_gain: f64,
    /// Largest off-diagonal term of the 2x2, relative to the gain.
    pub max_cross: f64,
    /// A sample moves the gain only when the model's speed over it is at least this [um/s].
    pub min_speed_um_s: f64,
    /// Displacement noise beyond the tracker's own estimate, per sample (other beads' flow,
    /// blur) [um].
    pub extra_noise_um: f64,
    /// Watch the state estimator's normalised innovations and say when its model no longer
    /// describes the bead (`model_mismatch`; [`crate::vision::innovation_monitor`]).
    pub mismatch_monitor: bool,
    /// The innovations' mean is taken over this long [s].
    pub mismatch_window_s: f64,
    /// The chi-square band's half-width, in standard normal deviations.
    pub mismatch_band_sigma: f64,
    /// Above the band this long without a break raises `model_mismatch` (back inside as long
    /// clears it) [s].
    pub mismatch_hold_s: f64,
    /// A timing identification commands its excitation for this long [s].
    pub timing_duration_s: f64,
    /// ... at this speed through the water [um/s].
    pub timing_speed_um_s: f64,
    /// The exposure is identified only when its 95 % interval is at most this wide [s].
    pub timing_exposure_tolerance_s: f64,
    /// The delay is refused when its 95 % interval is wider than this [s].
    pub timing_delay_tolerance_s: f64,
    /// Where an identified timing is saved and read at start (relative to the config file);
    /// "": `timing.toml` in the data directory, beside the camera's `calibration.toml`.
    pub timing_file: String,
}

impl Default for IdentificationConfig {
    fn default() -> Self {
        IdentificationConfig {
            enabled: true,
            direction_correction: true,
            direction_max_sigma: 0.03,
            apply_to_allocation: true,
            apply_to_estimator: true,
            apply_to_speeds: true,
            diameter_prior: true,
            diameter_samples: 10,
            forgetting_s: 5.0,
            prior_sigma: 0.3,
            cross_sigma: 0.1,
            min_gain: 0.3,
            max_gain: 3.0,
            max_cross: 0.3,
            min_speed_um_s: 30.0,
            extra_noise_um: 0.3,
            mismatch_monitor: true,
            mismatch_window_s: 3.0,
            mismatch_band_sigma: 3.3,
            mismatch_hold_s: 2.0,
            timing_duration_s: 6.0,
            timing_speed_um_s: 300.0,
            timing_exposure_tolerance_s: 0.003,
            timing_delay_tolerance_s: 0.012,
            timing_file: String::new(),
        }
    }
}

impl IdentificationConfig {
    /// Check every setting; errors name the key below `identification.`.
    pub fn validate(&self) -> Result<(), ParamError> {
        positive("forgetting_s", self.forgetting_s)?;
        in_range("prior_sigma", self.prior_sigma, 1e-3, 10.0)?;
        in_range("cross_sigma", self.cross_sigma, 1e-4, 1.0)?;
        in_range("direction_max_sigma", self.direction_max_sigma, 0.0, 1.0)?;
        in_range("min_gain", self.min_gain, 0.01, 1.0)?;
        in_range("max_gain", self.max_gain, 1.0, 100.0)?;
        in_range("max_cross", self.max_cross, 0.0, 1.0)?;
        in_range("min_speed_um_s", self.min_speed_um_s, 0.0, 1e4)?;
        in_range("extra_noise_um", self.extra_noise_um, 0.0, 100.0)?;
        in_range("mismatch_window_s", self.mismatch_window_s, 0.1, 600.0)?;
        in_range("mismatch_band_sigma", self.mismatch_band_sigma, 0.5, 10.0)?;
        in_range("mismatch_hold_s", self.mismatch_hold_s, 0.0, 600.0)?;
        in_range("timing_duration_s", self.timing_duration_s, 1.0, 60.0)?;
        in_range("timing_speed_um_s", self.timing_speed_um_s, 10.0, 2000.0)?;
        in_range(
            "timing_exposure_tolerance_s",
            self.timing_exposure_tolerance_s,
            1e-4,
            0.1,
        )?;
        in_range(
            "timing_delay_tolerance_s",
            self.timing_delay_tolerance_s,
            1e-4,
            0.1,
        )?;
        if !(1..=10_000).contains(&self.diameter_samples) {
            return Err(ParamError::new(
                "diameter_samples",
                format!("must be between 1 and 10000, got {}", self.diameter_samples),
            ));
        }
        Ok(())
    }

    /// The innovation monitor's settings at a loop of `rate_hz`: a window judges once it
    /// holds a third of the frames it would at that rate.
    pub fn monitor_settings(&self, rate_hz: f64) -> crate::vision::MonitorSettings {
        crate::vision::MonitorSettings {
            window_s: self.mismatch_window_s,
            band_sigma: self.mismatch_band_sigma,
            hold_s: self.mismatch_hold_s,
            min_samples: ((self.mismatch_window_s * rate_hz / 3.0).ceil() as usize).max(5),
        }
    }
}

/// One frame interval's evidence.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GainSample {
    /// Length of the interval [s].
    pub dt_s: f64,
    /// The model's displacement from the forces that acted over it [um].
    pub predicted_um: Vector2<f64>,
    /// The tracker's displacement over it [um].
    pub measured_um: Vector2<f64>,
    /// Variance of the measured displacement's noise per axis [um^2].
    pub noise_var_um2: f64,
}

/// Recursive least squares over `N` parameters, the first `G` of them gains (forgotten and
/// bounded), the last two the drift [um/s].
#[derive(Clone, Debug)]
struct Rls<const N: usize, const G: usize> {
    theta: SVector<f64, N>,
    p: SMatrix<f64, N, N>,
    prior_var: SVector<f64, N>,
}

impl<const N: usize, const G: usize> Rls<N, G> {
    fn new(theta: SVector<f64, N>, var: SVector<f64, N>) -> Self {
        Rls {
            theta,
            p: SMatrix::from_diagonal(&var),
            prior_var: var,
        }
    }

    /// The drift wanders: a random walk of `q` [(um/s)^2] on its two parameters.
    fn drift_walk(&mut self, q: f64) {
        self.p[(N - 2, N - 2)] += q;
        self.p[(N - 1, N - 1)] += q;
    }

    /// A full update with forgetting factor `lambda` on the gains.
    fn update(&mut self, h: &SMatrix<f64, 2, N>, y: Vector2<f64>, r: f64, lambda: f64) {
        let s = lambda.sqrt();
        for i in 0..G {
            for j in 0..N {
                self.p[(i, j)] /= s;
                self.p[(j, i)] /= s;
            }
        }
        let innovation = y - h * self.theta;
        let ph = self.p * h.transpose();
        let s_mat = h * ph + Matrix2::identity() * r;
        let Some(s_inv) = s_mat.try_inverse() else {
            return;
        };
        let k = ph * s_inv;
        self.theta += k * innovation;
        // Joseph form keeps P symmetric and positive.
        let ikh = SMatrix::<f64, N, N>::identity() - k * h;
        self.p = ikh * self.p * ikh.transpose() + k * k.transpose() * r;
        // Never less certain than the prior.
        for i in 0..G {
            let cap = self.prior_var[i];
            if self.p[(i, i)] > cap {
                let f = (cap / self.p[(i, i)]).sqrt();
                for j in 0..N {
                    self.p[(i, j)] *= f;
                    self.p[(j, i)] *= f;
                }
            }
        }
    }

    /// Only the drift from this sample, the gains taken as they are: `y - (gain part)` is
    /// `b dt + e`.
    fn update_drift(&mut self, gain_part: Vector2<f64>, y: Vector2<f64>, dt: f64, r: f64) {
        for axis in 0..2 {
            let i = N - 2 + axis;
            let pbb = self.p[(i, i)];
            let s = dt * dt * pbb + r;
            let k = pbb * dt / s;
            let innovation = y[axis] - gain_part[axis] - dt * self.theta[i];
            self.theta[i] += k * innovation;
            self.p[(i, i)] = (1.0 - k * dt) * pbb;
        }
    }
}

/// What the identification knows now.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GainEstimate {
    /// Scalar gain: the bead's speed over the model's.
    pub force_gain: f64,
    /// Its standard deviation.
    pub force_gain_sigma: f64,
    /// The 2x2 gain divided by the scalar one (identity: the error is a pure scale).
    pub direction_correction: Matrix2<f64>,
    /// The gain the identification started from (the measured diameter's).
    pub prior_gain: f64,
    /// Samples that moved the gain, and all samples.
    pub excited_samples: u64,
    pub samples: u64,
    /// The drift the least squares carries [um/s].
    pub drift_um_s: Vector2<f64>,
}

/// The force-gain identification of the steered bead; see the module doc.
#[derive(Clone, Debug)]
pub struct ForceGainIdentifier {
    config: IdentificationConfig,
    /// Drift intensity `2 sigma^2 / tau` [(um/s)^2 / s].
    drift_intensity: f64,
    drift_var: f64,
    prior_gain: f64,
    scalar: Rls<3, 1>,
    matrix: Rls<6, 4>,
    samples: u64,
    excited: u64,
    diameter_sum_um: f64,
    diameter_count: u32,
}

impl ForceGainIdentifier {
    /// Start at gain 1 with the drift statistics the estimator is told [um/s, s].
    pub fn new(
        config: &IdentificationConfig,
        drift_sigma_um_s: f64,
        drift_correlation_s: f64,
    ) -> Self {
        let drift_var = drift_sigma_um_s.max(0.0).powi(2);
        let mut id = ForceGainIdentifier {
            config: config.clone(),
            drift_intensity: 2.0 * drift_var / drift_correlation_s.max(1e-6),
            drift_var,
            prior_gain: 1.0,
            scalar: Rls::new(SVector::zeros(), SVector::repeat(1.0)),
            matrix: Rls::new(SVector::zeros(), SVector::repeat(1.0)),
            samples: 0,
            excited: 0,
            diameter_sum_um: 0.0,
            diameter_count: 0,
        };
        id.restart(1.0);
        id
    }

    /// Forget everything (a new bead): back to gain 1 until its diameter is measured.
    pub fn reset(&mut self) {
        self.diameter_sum_um = 0.0;
        self.diameter_count = 0;
        self.restart(1.0);
    }

    fn restart(&mut self, prior: f64) {
        let prior = prior.clamp(self.config.min_gain, self.config.max_gain);
        self.prior_gain = prior;
        let gv = (self.config.prior_sigma * prior).powi(2);
        let cv = (self.config.cross_sigma * prior).powi(2);
        let dv = self.drift_var.max(1e-6);
        self.scalar = Rls::new(
            SVector::from([prior, 0.0, 0.0]),
            SVector::from([gv, dv, dv]),
        );
        self.matrix = Rls::new(
            SVector::from([prior, 0.0, 0.0, prior, 0.0, 0.0]),
            SVector::from([gv, cv, cv, gv, dv, dv]),
        );
        self.samples = 0;
        self.excited = 0;
    }

    /// A measured diameter of the steered bead [um] against the model's `model_diameter_um`:
    /// while nothing has moved the gain, the prior becomes `(D / D0)^2` over the mean of the
    /// first `diameter_samples` measurements.
    pub fn diameter(&mut self, measured_um: f64, model_diameter_um: f64) {
        let wanted =
            self.config.diameter_prior && self.diameter_count < self.config.diameter_samples;
        let usable = measured_um.is_finite()
            && measured_um > 0.0
            && model_diameter_um.is_finite()
            && model_diameter_um > 0.0;
        if !(wanted && usable) {
            return;
        }
        self.diameter_sum_um += measured_um;
        self.diameter_count += 1;
        if self.diameter_count == self.config.diameter_samples && self.excited == 0 {
            let mean = self.diameter_sum_um / f64::from(self.diameter_count);
            self.restart((mean / model_diameter_um).powi(2));
        }
    }

    /// The mean measured diameter so far [um], once there is one.
    pub fn measured_diameter_um(&self) -> Option<f64> {
        (self.diameter_count > 0).then(|| self.diameter_sum_um / f64::from(self.diameter_count))
    }

    /// One frame interval's evidence; refused (returns false) when it is not a number or has
    /// no length.
    pub fn update(&mut self, s: &GainSample) -> bool {
        let ok = s.dt_s.is_finite()
            && s.dt_s > 0.0
            && s.predicted_um.iter().all(|v| v.is_finite())
            && s.measured_um.iter().all(|v| v.is_finite())
            && s.noise_var_um2.is_finite()
            && s.noise_var_um2 >= 0.0;
        if !ok {
            return false;
        }
        let dt = s.dt_s;
        let r = s.noise_var_um2 + self.config.extra_noise_um.powi(2) + 1e-12;
        let q = self.drift_intensity * dt;
        self.scalar.drift_walk(q);
        self.matrix.drift_walk(q);
        self.samples += 1;
        let d = s.predicted_um;
        let y = s.measured_um;
        let excited = d.norm() / dt >= self.config.min_speed_um_s && d.norm() > 0.0;
        if excited {
            self.excited += 1;
            let lambda = (-dt / self.config.forgetting_s).exp();
            let hs = SMatrix::<f64, 2, 3>::new(d.x, dt, 0.0, d.y, 0.0, dt);
            self.scalar.update(&hs, y, r, lambda);
            let hm =
                SMatrix::<f64, 2, 6>::new(d.x, d.y, 0.0, 0.0, dt, 0.0, 0.0, 0.0, d.x, d.y, 0.0, dt);
            self.matrix.update(&hm, y, r, lambda);
            self.bound();
        } else {
            let g = self.scalar.theta[0];
            self.scalar.update_drift(d * g, y, dt, r);
            let m = self.gain_matrix();
            self.matrix.update_drift(m * d, y, dt, r);
        }
        true
    }

    fn bound(&mut self) {
        let (lo, hi) = (self.config.min_gain, self.config.max_gain);
        self.scalar.theta[0] = self.scalar.theta[0].clamp(lo, hi);
        let t = &mut self.matrix.theta;
        t[0] = t[0].clamp(lo, hi);
        t[3] = t[3].clamp(lo, hi);
        let cross = self.config.max_cross * 0.5 * (t[0] + t[3]);
        t[1] = t[1].clamp(-cross, cross);
        t[2] = t[2].clamp(-cross, cross);
    }

    /// The identified 2x2 gain `M`: the bead's velocity is `M` times the model's.
    pub fn gain_matrix(&self) -> Matrix2<f64> {
        let t = &self.matrix.theta;
        Matrix2::new(t[0], t[1], t[2], t[3])
    }

    /// The scalar gain.
    pub fn gain(&self) -> f64 {
        self.scalar.theta[0]
    }

    /// The 2x2 is determined: every term's standard deviation within `direction_max_sigma`
    /// of the gain.
    pub fn direction_determined(&self) -> bool {
        let limit = self.config.direction_max_sigma * self.gain();
        (0..4).all(|i| self.matrix.p[(i, i)].max(0.0).sqrt() <= limit)
    }

    /// The gain the allocation and the estimator act with: the 2x2 when
    /// `direction_correction` and it is determined, else the scalar times the identity.
    pub fn applied_matrix(&self) -> Matrix2<f64> {
        if self.config.direction_correction && self.direction_determined() {
            self.gain_matrix()
        } else {
            Matrix2::identity() * self.gain()
        }
    }

    pub fn estimate(&self) -> GainEstimate {
        let g = self.gain();
        GainEstimate {
            force_gain: g,
            force_gain_sigma: self.scalar.p[(0, 0)].max(0.0).sqrt(),
            direction_correction: self.gain_matrix() / g,
            prior_gain: self.prior_gain,
            excited_samples: self.excited,
            samples: self.samples,
            drift_um_s: Vector2::new(self.scalar.theta[1], self.scalar.theta[2]),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_distr::StandardNormal;

    /// A synthetic overdamped plant: each interval the model predicts `d`, the bead moves
    /// `truth d + drift dt + noise` (the drift an Ornstein-Uhlenbeck process).
    fn run(
        id: &mut ForceGainIdentifier,
        truth: Matrix2<f64>,
        speed_um_s: f64,
        seconds: f64,
        seed: u64,
    ) {
        let mut rng = rand_xoshiro::Xoshiro256PlusPlus::seed_from_u64(seed);
        let dt = 1.0 / 30.0;
        let (sigma_d, tau) = (15.0, 3.0);
        let noise = 0.1;
        let mut drift = Vector2::new(10.0, -5.0);
        let steps = (seconds / dt) as usize;
        for k in 0..steps {
            let t = k as f64 * dt;
            // A circle of period 2 s: the force turns through every direction.
            let a = std::f64::consts::TAU * t / 2.0;
            let v = Vector2::new(a.cos(), a.sin()) * speed_um_s;
            let d = v * dt;
            let phi = (-dt / tau).exp();
            let kick = sigma_d * (1.0 - phi * phi).sqrt();
            drift = drift * phi
                + Vector2::new(
                    rng.sample::<f64, _>(StandardNormal),
                    rng.sample::<f64, _>(StandardNormal),
                ) * kick;
            let e = Vector2::new(
                rng.sample::<f64, _>(StandardNormal),
                rng.sample::<f64, _>(StandardNormal),
            ) * noise
                * std::f64::consts::SQRT_2;
            let y = truth * d + drift * dt + e;
            assert!(id.update(&GainSample {
                dt_s: dt,
                predicted_um: d,
                measured_um: y,
                noise_var_um2: 2.0 * noise * noise,
            }));
        }
    }

    fn identifier() -> ForceGainIdentifier {
        ForceGainIdentifier::new(&IdentificationConfig::default(), 15.0, 3.0)
    }

    #[test]
    fn converges_to_a_known_scalar_gain_within_five_seconds() {
        for (truth, seed) in [(0.6, 1), (1.4, 2), (0.85, 3)] {
            let mut id = identifier();
            run(&mut id, Matrix2::identity() * truth, 300.0, 5.0, seed);
            let e = id.estimate();
            assert!(
                (e.force_gain - truth).abs() < 0.02 * truth,
                "truth {truth}: identified {}",
                e.force_gain
            );
            assert!(
                e.force_gain_sigma < 0.02 * truth,
                "sigma {}",
                e.force_gain_sigma
            );
            // The 2x2 of a pure scale is the identity.
            let c = e.direction_correction;
            assert!((c - Matrix2::identity()).abs().max() < 0.03, "{c}");
        }
    }

    #[test]
    fn the_two_by_two_finds_a_turned_and_anisotropic_gain() {
        let turn = 3f64.to_radians();
        let truth = Matrix2::new(turn.cos(), -turn.sin(), turn.sin(), turn.cos())
            * Matrix2::new(1.2, 0.0, 0.0, 0.9);
        let mut id = identifier();
        run(&mut id, truth, 300.0, 8.0, 4);
        let m = id.gain_matrix();
        assert!(
            (m - truth).abs().max() < 0.02,
            "identified {m}, truth {truth}"
        );
        // The scalar is the mean gain in between.
        assert!((id.gain() - 1.05).abs() < 0.05, "{}", id.gain());
        assert!(id.direction_determined());
        assert_eq!(id.applied_matrix(), m);
    }

    #[test]
    fn motion_along_one_line_does_not_determine_the_two_by_two() {
        let mut id = identifier();
        let dt = 1.0 / 30.0;
        for _ in 0..300 {
            let d = Vector2::new(0.8, 0.6) * 300.0 * dt;
            id.update(&GainSample {
                dt_s: dt,
                predicted_um: d,
                measured_um: d * 1.2,
                noise_var_um2: 0.02,
            });
        }
        assert!((id.gain() - 1.2).abs() < 0.02, "{}", id.gain());
        assert!(!id.direction_determined());
        assert_eq!(id.applied_matrix(), Matrix2::identity() * id.gain());
    }

    #[test]
    fn refuses_to_move_without_excitation() {
        let mut id = identifier();
        // The bead held still against a drift: the model's force is tiny.
        let mut rng = rand_xoshiro::Xoshiro256PlusPlus::seed_from_u64(9);
        for _ in 0..600 {
            let d = Vector2::new(0.1, -0.1);
            let y = Vector2::new(
                rng.sample::<f64, _>(StandardNormal),
                rng.sample::<f64, _>(StandardNormal),
            ) * 0.5;
            id.update(&GainSample {
                dt_s: 1.0 / 30.0,
                predicted_um: d,
                measured_um: y,
                noise_var_um2: 0.1,
            });
        }
        let e = id.estimate();
        assert_eq!(e.force_gain, 1.0);
        assert_eq!(id.gain_matrix(), Matrix2::identity());
        assert_eq!(e.excited_samples, 0);
        // No wind-up: as uncertain as the prior, not more.
        assert!(
            (e.force_gain_sigma - 0.3).abs() < 1e-12,
            "{}",
            e.force_gain_sigma
        );
    }

    #[test]
    fn stays_within_its_bounds_and_refuses_what_is_not_a_number() {
        let mut id = identifier();
        run(&mut id, Matrix2::identity() * 20.0, 300.0, 3.0, 5);
        assert_eq!(id.gain(), 3.0);
        assert!(!id.update(&GainSample {
            dt_s: f64::NAN,
            predicted_um: Vector2::zeros(),
            measured_um: Vector2::zeros(),
            noise_var_um2: 0.0,
        }));
        assert!(!id.update(&GainSample {
            dt_s: 0.03,
            predicted_um: Vector2::new(f64::INFINITY, 0.0),
            measured_um: Vector2::zeros(),
            noise_var_um2: 0.0,
        }));
    }

    #[test]
    fn the_measured_diameter_sets_the_prior() {
        let mut id = identifier();
        for _ in 0..10 {
            id.diameter(105.0, 100.0);
        }
        assert!((id.gain() - 1.1025).abs() < 1e-12);
        assert!((id.estimate().prior_gain - 1.1025).abs() < 1e-12);
        // Once more samples come, the prior stays; a reset forgets it.
        id.diameter(200.0, 100.0);
        assert!((id.gain() - 1.1025).abs() < 1e-12);
        id.reset();
        assert_eq!(id.gain(), 1.0);
    }

    #[test]
    fn settings_out_of_range_are_refused_by_name() {
        let c = IdentificationConfig {
            min_gain: 0.0,
            ..IdentificationConfig::default()
        };
        assert_eq!(c.validate().unwrap_err().key, "min_gain");
        assert!(IdentificationConfig::default().validate().is_ok());
    }
}
