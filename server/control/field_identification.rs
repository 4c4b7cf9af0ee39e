//! Field self-calibration from the bead's own motion (issue 26, item 3): per-coil gain, in-plane
//! offset and tilt of the field model fitted to the velocities the bead is seen to move at under
//! known currents. Pure: samples in, a fit out; no I/O, no clock.
//!
//! It lives in `control`, beside the online force-gain identification ([`super::identification`])
//! it complements, rather than in `physics`, because its figure of merit (the force-direction
//! error of the allocator's largest-force currents, [`force_direction_errors`]) is the optimal
//! allocator's, and `physics` does not depend on `control`.
//!
//! # The model
//! The calibrated field is [`MismatchedField`] over the nominal model (the parametrisation the
//! twin's plant uses: coil i's field scaled by its gain g_i, turned by theta_i about its centre,
//! moved by d_i; see `physics::mismatch`). A sample at position p [um] with currents I [A] is
//! predicted to move at (the bead's terminal velocity, PHYSICS.md "Force on the particle")
//!
//!   v(p, I) = k F(p, I; g, d, theta) / c + v_drift          [um/s]
//!
//! with F = G m the force on the configured bead (`BeadModel::magnetic_force`, saturation
//! included), c its Stokes drag, k a free overall velocity scale and v_drift a constant drift
//! (what is left of the water's drift after the excitation's rest windows took it out,
//! [`super::field_excitation`]).
//!
//! # What cannot be separated
//! The force is quadratic in the field, so a common factor lambda on every coil's gain is
//! exactly a factor lambda^2 on k, and k itself is the product of the bead's alpha and volume
//! (the force-gain identification's business), the field's overall scale and the drag: none of
//! these can be told apart from the bead's motion. The fit therefore fixes the geometric mean
//! of the four gains to 1 (it fits u_i = ln g_i for three coils, u_-y = -(u_+x + u_-x + u_+y))
//! and leaves k free; the gains it reports are relative gains, and the saved calibration applies
//! only them (scale 1), leaving the magnitude to the force-gain identification. Tilt and an
//! offset across a coil's axis both move the coil's field sideways in the view (a tilt theta
//! about a centre L away moves it by about theta L) and differ only by the field's turn theta:
//! they are separable in principle and the covariance says how well in practice. Any other
//! degeneracy the data leaves (one position only, a coil never driven) shows as a
//! rank-deficient Jacobian or a sigma above its limit, and the parameter is refused by name
//! (`coil[-y].offset_y`).
//!
//! # The fit
//! Levenberg-Marquardt (the `levenberg-marquardt` crate, MINPACK's algorithm) on the residuals
//! (v_measured - v_model) / sigma of both components of every sample, with a central-difference
//! Jacobian. The covariance is s^2 (J^T J)^-1 with s^2 the reduced chi-square (the samples'
//! sigmas are estimates), from the SVD of J.

use std::sync::Arc;

use levenberg_marquardt::{LeastSquaresProblem, LevenbergMarquardt};
use nalgebra::{DMatrix, DVector, Dyn, Owned, Vector2};
use serde::{Deserialize, Serialize};

use super::allocator::Allocator;
use super::force_map::ForceMap;
use super::optimal_allocator::OptimalAllocator;
use crate::physics::mismatch::MismatchedField;
use crate::physics::{superpose, BeadModel, CoilId, Currents, FieldModel, ForceModel};

/// One observation: the bead at `position_um` moved at `velocity_um_s` while the coils carried
/// `currents_a` (the water's drift already taken out as well as the excitation could).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct VelocitySample {
    /// Where the bead was (the middle of the window) [um].
    pub position_um: [f64; 2],
    /// `[+x, -x, +y, -y]` [A].
    pub currents_a: [f64; 4],
    /// Measured velocity over ground [um/s].
    pub velocity_um_s: [f64; 2],
    /// Standard deviation of each component of the measured velocity [um/s].
    pub sigma_um_s: f64,
}

/// One coil's deviation from the nominal model.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct CoilParams {
    /// Gain relative to the four coils' geometric mean (dimensionless).
    pub gain: f64,
    /// In-plane shift of the coil [um].
    pub offset_um: [f64; 2],
    /// In-plane turn about the coil's centre, counter-clockwise [deg].
    pub tilt_deg: f64,
}

impl CoilParams {
    pub const NOMINAL: CoilParams = CoilParams {
        gain: 1.0,
        offset_um: [0.0, 0.0],
        tilt_deg: 0.0,
    };
}

/// The four coils' parameters, `[+x, -x, +y, -y]`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct FieldParams {
    pub coils: [CoilParams; 4],
}

impl FieldParams {
    pub const NOMINAL: FieldParams = FieldParams {
        coils: [CoilParams::NOMINAL; 4],
    };

    /// `nominal` with these parameters: each coil's gain, turn about its centre
    /// (`pivots_m`, [`crate::config::coil_pivots_m`]) and shift; overall scale 1.
    pub fn apply(
        &self,
        nominal: Arc<dyn FieldModel>,
        pivots_m: [Vector2<f64>; 4],
    ) -> MismatchedField {
        MismatchedField {
            inner: nominal,
            scale: 1.0,
            offsets_m: self
                .coils
                .map(|c| Vector2::new(c.offset_um[0], c.offset_um[1]) * 1e-6),
            gains: self.coils.map(|c| c.gain),
            tilts_rad: self.coils.map(|c| c.tilt_deg.to_radians()),
            pivots_m,
        }
    }
}

/// When the fit calls a parameter determined.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct FitLimits {
    /// Largest sigma of a relative gain (dimensionless). Default 0.005 (half the 1 %).
    pub gain_sigma: f64,
    /// Largest sigma of an offset component [um]. Default 50 (half the 100 um).
    pub offset_sigma_um: f64,
    /// Largest sigma of a tilt [deg]. Default 0.15 (half the 0.3 deg).
    pub tilt_sigma_deg: f64,
    /// A singular value of the column-normalised Jacobian below this fraction of the largest
    /// makes its direction undetermined. Default 1e-6.
    pub rank_tolerance: f64,
    /// Largest p95 sigma of the fitted model's force directions over the view
    /// ([`direction_sigmas_deg`]) for the calibration to be saved when single parameters are
    /// not separately determined [deg]. Default 1 (the goal for the force-direction
    /// error: a calibration whose directions are less certain than that is not worth applying).
    pub direction_sigma_deg: f64,
}

impl Default for FitLimits {
    fn default() -> Self {
        FitLimits {
            gain_sigma: 0.005,
            offset_sigma_um: 50.0,
            tilt_sigma_deg: 0.15,
            rank_tolerance: 1e-6,
            direction_sigma_deg: 1.0,
        }
    }
}

/// A fitted parameter with its standard deviation.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct FittedParameter {
    /// `coil[+x].gain`, `coil[-y].offset_y`, `coil[+y].tilt`, `velocity_scale`, `drift_x`.
    pub name: String,
    pub value: f64,
    /// One standard deviation from the covariance; infinite where the Jacobian is
    /// rank-deficient in it.
    pub sigma: f64,
    /// `"1"`, `"um"`, `"deg"`, `"um/s"`.
    pub unit: &'static str,
    /// False when the data cannot determine it (`why` says how).
    pub determined: bool,
    pub why: Option<String>,
}

/// What [`fit_field`] found.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct FieldFit {
    pub params: FieldParams,
    /// Measured speed over the nominal-bead, unit-gain model's (alpha, field scale, drag and
    /// the force gain in one number; not applied to the field).
    pub velocity_scale: f64,
    /// Constant drift left in the samples [um/s].
    pub drift_um_s: [f64; 2],
    /// RMS of the velocity residual over both components with the nominal field (and its own
    /// best velocity scale and drift) [um/s].
    pub residual_rms_before_um_s: f64,
    /// The same with the fitted field [um/s].
    pub residual_rms_after_um_s: f64,
    /// Every fitted parameter with its sigma, the relative gains of all four coils included.
    pub parameters: Vec<FittedParameter>,
    /// The names of the parameters the data cannot determine; empty when all are.
    pub not_determined: Vec<String>,
    /// Rank of the Jacobian (of `n_parameters`).
    pub rank: usize,
    /// Singular values of the column-normalised Jacobian over the largest, descending.
    pub relative_singular_values: Vec<f64>,
    pub n_parameters: usize,
    pub n_samples: usize,
    /// Levenberg-Marquardt's function evaluations.
    pub evaluations: usize,
    /// The fit's parameter vector and its covariance, in the fit's own units (see
    /// [`direction_sigmas_deg`]).
    #[serde(skip)]
    pub solution: DVector<f64>,
    #[serde(skip)]
    pub covariance: DMatrix<f64>,
    /// MINPACK's termination reason.
    pub termination: String,
}

/// Why the fit could not run at all.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum FieldFitError {
    #[error("{got} samples are too few: the fit of {parameters} parameters needs at least {needed} (two components each)")]
    TooFewSamples {
        got: usize,
        needed: usize,
        parameters: usize,
    },
    #[error("sample {index}: {what}")]
    BadSample { index: usize, what: String },
    #[error("no sample moves the bead: every current is zero")]
    NoExcitation,
}

/// The fit's free parameters: three log-gains (percent), per coil offset x, y [100 um] and tilt
/// [deg], the velocity scale over its start value, the drift [10 um/s]. Units chosen so each is
/// of order one.
const N_PARAMS: usize = 3 + 4 * 3 + 1 + 2;
const SCALE_INDEX: usize = 15;
const DRIFT_INDEX: usize = 16;

fn coil_base(coil: usize) -> usize {
    3 + 3 * coil
}

/// The field parameters of a parameter vector.
fn unpack(x: &DVector<f64>) -> FieldParams {
    let u = [x[0], x[1], x[2], -(x[0] + x[1] + x[2])];
    FieldParams {
        coils: std::array::from_fn(|i| {
            let b = coil_base(i);
            CoilParams {
                gain: (u[i] * 0.01).exp(),
                offset_um: [x[b] * 100.0, x[b + 1] * 100.0],
                tilt_deg: x[b + 2],
            }
        }),
    }
}

/// The velocity [um/s] the nominal-scale model gives each sample under `params`, per unit k.
fn model_velocities(
    nominal: &Arc<dyn FieldModel>,
    pivots_m: [Vector2<f64>; 4],
    bead: &BeadModel,
    params: &FieldParams,
    samples: &[VelocitySample],
) -> Vec<Vector2<f64>> {
    let field = params.apply(nominal.clone(), pivots_m);
    samples
        .iter()
        .map(|s| {
            let p_m = Vector2::new(s.position_um[0], s.position_um[1]) * 1e-6;
            let b = superpose(&field.coil_fields(p_m), &Currents(s.currents_a));
            bead.terminal_velocity(bead.magnetic_force(&b)) * 1e6
        })
        .collect()
}

struct Problem<'a> {
    nominal: &'a Arc<dyn FieldModel>,
    pivots_m: [Vector2<f64>; 4],
    bead: &'a BeadModel,
    samples: &'a [VelocitySample],
    /// The velocity scale the scale parameter multiplies.
    k0: f64,
    x: DVector<f64>,
}

impl Problem<'_> {
    fn residuals_at(&self, x: &DVector<f64>) -> DVector<f64> {
        let v = model_velocities(
            self.nominal,
            self.pivots_m,
            self.bead,
            &unpack(x),
            self.samples,
        );
        let k = self.k0 * x[SCALE_INDEX];
        let drift = Vector2::new(x[DRIFT_INDEX], x[DRIFT_INDEX + 1]) * 10.0;
        let mut r = DVector::zeros(2 * self.samples.len());
        for (j, (s, v)) in self.samples.iter().zip(&v).enumerate() {
            let model = v * k + drift;
            r[2 * j] = (s.velocity_um_s[0] - model.x) / s.sigma_um_s;
            r[2 * j + 1] = (s.velocity_um_s[1] - model.y) / s.sigma_um_s;
        }
        r
    }

    /// Central differences; steps small against each parameter's scale (0.001 % of gain,
    /// 0.1 um, 0.001 deg) but far above rounding.
    fn jacobian_at(&self, x: &DVector<f64>) -> DMatrix<f64> {
        let m = 2 * self.samples.len();
        let mut j = DMatrix::zeros(m, N_PARAMS);
        for p in 0..N_PARAMS {
            let h = 1e-3;
            let (mut up, mut down) = (x.clone(), x.clone());
            up[p] += h;
            down[p] -= h;
            let d = (self.residuals_at(&up) - self.residuals_at(&down)) / (2.0 * h);
            j.set_column(p, &d);
        }
        j
    }
}

impl LeastSquaresProblem<f64, Dyn, Dyn> for Problem<'_> {
    type ResidualStorage = Owned<f64, Dyn>;
    type JacobianStorage = Owned<f64, Dyn, Dyn>;
    type ParameterStorage = Owned<f64, Dyn>;

    fn set_params(&mut self, x: &DVector<f64>) {
        self.x.copy_from(x);
    }

    fn params(&self) -> DVector<f64> {
        self.x.clone()
    }

    fn residuals(&self) -> Option<DVector<f64>> {
        let r = self.residuals_at(&self.x);
        r.iter().all(|v| v.is_finite()).then_some(r)
    }

    fn jacobian(&self) -> Option<DMatrix<f64>> {
        let j = self.jacobian_at(&self.x);
        j.iter().all(|v| v.is_finite()).then_some(j)
    }
}

/// The velocity scale and drift that fit `samples` best with the field fixed (linear least
/// squares in k, drift_x, drift_y), and the RMS residual they leave [um/s].
fn best_scale_and_drift(
    model: &[Vector2<f64>],
    samples: &[VelocitySample],
) -> (f64, Vector2<f64>, f64) {
    let mut a = DMatrix::zeros(2 * samples.len(), 3);
    let mut b = DVector::zeros(2 * samples.len());
    for (j, (s, v)) in samples.iter().zip(model).enumerate() {
        let w = 1.0 / s.sigma_um_s;
        a[(2 * j, 0)] = v.x * w;
        a[(2 * j, 1)] = w;
        a[(2 * j + 1, 0)] = v.y * w;
        a[(2 * j + 1, 2)] = w;
        b[2 * j] = s.velocity_um_s[0] * w;
        b[2 * j + 1] = s.velocity_um_s[1] * w;
    }
    let solution = a
        .clone()
        .svd(true, true)
        .solve(&b, 1e-12)
        .unwrap_or_else(|_| DVector::from_vec(vec![1.0, 0.0, 0.0]));
    let (k, drift) = (solution[0], Vector2::new(solution[1], solution[2]));
    (k, drift, rms_residual(model, k, drift, samples))
}

fn rms_residual(
    model: &[Vector2<f64>],
    k: f64,
    drift: Vector2<f64>,
    samples: &[VelocitySample],
) -> f64 {
    let sum: f64 = samples
        .iter()
        .zip(model)
        .map(|(s, v)| {
            (Vector2::new(s.velocity_um_s[0], s.velocity_um_s[1]) - (v * k + drift)).norm_squared()
        })
        .sum();
    (sum / (2 * samples.len()).max(1) as f64).sqrt()
}

fn check_samples(samples: &[VelocitySample]) -> Result<(), FieldFitError> {
    let needed = N_PARAMS.div_ceil(2) + 1;
    if samples.len() < needed {
        return Err(FieldFitError::TooFewSamples {
            got: samples.len(),
            needed,
            parameters: N_PARAMS,
        });
    }
    for (index, s) in samples.iter().enumerate() {
        let finite = s.position_um.iter().all(|v| v.is_finite())
            && s.currents_a.iter().all(|v| v.is_finite())
            && s.velocity_um_s.iter().all(|v| v.is_finite());
        if !finite {
            return Err(FieldFitError::BadSample {
                index,
                what: "a value is not a finite number".into(),
            });
        }
        if !(s.sigma_um_s.is_finite() && s.sigma_um_s > 0.0) {
            return Err(FieldFitError::BadSample {
                index,
                what: format!("sigma_um_s must be positive, got {}", s.sigma_um_s),
            });
        }
    }
    if samples
        .iter()
        .all(|s| s.currents_a.iter().all(|&i| i == 0.0))
    {
        return Err(FieldFitError::NoExcitation);
    }
    Ok(())
}

/// Fit per-coil gain, offset and tilt of `nominal` to `samples` (module doc). `pivots_m` are
/// the coils' centres the tilts turn about; `bead` the configured bead.
pub fn fit_field(
    nominal: Arc<dyn FieldModel>,
    pivots_m: [Vector2<f64>; 4],
    bead: &BeadModel,
    samples: &[VelocitySample],
    limits: &FitLimits,
) -> Result<FieldFit, FieldFitError> {
    check_samples(samples)?;
    let nominal_v = model_velocities(&nominal, pivots_m, bead, &FieldParams::NOMINAL, samples);
    let (k0, drift0, before) = best_scale_and_drift(&nominal_v, samples);
    let k0 = if k0.is_finite() && k0 > 0.0 { k0 } else { 1.0 };
    let mut x0 = DVector::zeros(N_PARAMS);
    x0[SCALE_INDEX] = 1.0;
    x0[DRIFT_INDEX] = drift0.x / 10.0;
    x0[DRIFT_INDEX + 1] = drift0.y / 10.0;
    let problem = Problem {
        nominal: &nominal,
        pivots_m,
        bead,
        samples,
        k0,
        x: x0,
    };
    let (problem, report) = LevenbergMarquardt::new()
        .with_patience(200)
        .minimize(problem);
    let x = problem.x.clone();
    let params = unpack(&x);
    let k = k0 * x[SCALE_INDEX];
    let drift = Vector2::new(x[DRIFT_INDEX], x[DRIFT_INDEX + 1]) * 10.0;
    let fitted_v = model_velocities(&nominal, pivots_m, bead, &params, samples);
    let after = rms_residual(&fitted_v, k, drift, samples);

    // Covariance in the fit's own units from the SVD of the Jacobian (columns normalised, so
    // the rank test does not depend on the units).
    let j = problem.jacobian_at(&x);
    let m = j.nrows();
    let norms: Vec<f64> = (0..N_PARAMS).map(|c| j.column(c).norm()).collect();
    let mut jn = j.clone();
    for (c, &n) in norms.iter().enumerate() {
        if n > 0.0 {
            jn.column_mut(c).unscale_mut(n);
        }
    }
    let svd = jn.svd(false, true);
    let v_t = svd
        .v_t
        .clone()
        .unwrap_or_else(|| DMatrix::identity(N_PARAMS, N_PARAMS));
    let s_max = svd.singular_values.max();
    let rss = problem.residuals_at(&x).norm_squared();
    let reduced_chi2 = rss / (m.saturating_sub(N_PARAMS)).max(1) as f64;
    let mut covariance = DMatrix::zeros(N_PARAMS, N_PARAMS);
    let mut null_weight = [0.0f64; N_PARAMS];
    let mut rank = 0;
    for (k_sv, &s) in svd.singular_values.iter().enumerate() {
        let v = v_t.row(k_sv).transpose();
        if s > limits.rank_tolerance * s_max && s > 0.0 {
            rank += 1;
            covariance += &v * v.transpose() / (s * s);
        } else {
            for p in 0..N_PARAMS {
                null_weight[p] = null_weight[p].max(v[p].abs());
            }
        }
    }
    for p in 0..N_PARAMS {
        if norms[p] == 0.0 {
            null_weight[p] = 1.0;
        }
    }
    // Back from normalised columns to the fit's units, then the reduced chi-square.
    let covariance = DMatrix::from_fn(N_PARAMS, N_PARAMS, |a, b| {
        let (na, nb) = (norms[a], norms[b]);
        if na > 0.0 && nb > 0.0 {
            covariance[(a, b)] / (na * nb) * reduced_chi2
        } else {
            f64::INFINITY
        }
    });
    let null = |p: usize| null_weight[p] > 0.05;

    let mut parameters = Vec::new();
    let mut put = |name: String,
                   value: f64,
                   sigma: f64,
                   unit: &'static str,
                   limit: f64,
                   rank_deficient: bool| {
        let (determined, why) = if rank_deficient || !sigma.is_finite() {
            (
                false,
                Some("the Jacobian is rank-deficient in it: the data do not constrain it".into()),
            )
        } else if sigma > limit {
            (
                false,
                Some(format!(
                    "sigma {sigma:.3} {unit} is above the limit {limit} {unit}"
                )),
            )
        } else {
            (true, None)
        };
        parameters.push(FittedParameter {
            name,
            value,
            sigma,
            unit,
            determined,
            why,
        });
    };
    // Log-gains u_0..u_2 free, u_3 = -(u_0 + u_1 + u_2): its variance is 1^T C 1.
    for (i, coil) in CoilId::ALL.iter().enumerate() {
        let (var_u, deficient) = if i < 3 {
            (covariance[(i, i)], null(i))
        } else {
            let mut v = 0.0;
            for a in 0..3 {
                for b in 0..3 {
                    v += covariance[(a, b)];
                }
            }
            (v, null(0) || null(1) || null(2))
        };
        let g = params.coils[i].gain;
        put(
            format!("coil[{coil}].gain"),
            g,
            var_u.max(0.0).sqrt() * 0.01 * g,
            "1",
            limits.gain_sigma,
            deficient,
        );
    }
    for (i, coil) in CoilId::ALL.iter().enumerate() {
        let b = coil_base(i);
        let c = params.coils[i];
        for (axis, name) in ["offset_x", "offset_y"].iter().enumerate() {
            put(
                format!("coil[{coil}].{name}"),
                c.offset_um[axis],
                covariance[(b + axis, b + axis)].max(0.0).sqrt() * 100.0,
                "um",
                limits.offset_sigma_um,
                null(b + axis),
            );
        }
        put(
            format!("coil[{coil}].tilt"),
            c.tilt_deg,
            covariance[(b + 2, b + 2)].max(0.0).sqrt(),
            "deg",
            limits.tilt_sigma_deg,
            null(b + 2),
        );
    }
    put(
        "velocity_scale".into(),
        k,
        covariance[(SCALE_INDEX, SCALE_INDEX)].max(0.0).sqrt() * k0,
        "1",
        f64::INFINITY,
        null(SCALE_INDEX),
    );
    for (axis, name) in ["drift_x", "drift_y"].iter().enumerate() {
        put(
            (*name).into(),
            drift[axis],
            covariance[(DRIFT_INDEX + axis, DRIFT_INDEX + axis)]
                .max(0.0)
                .sqrt()
                * 10.0,
            "um/s",
            f64::INFINITY,
            null(DRIFT_INDEX + axis),
        );
    }
    let not_determined = parameters
        .iter()
        .filter(|p| !p.determined)
        .map(|p| p.name.clone())
        .collect();
    Ok(FieldFit {
        params,
        velocity_scale: k,
        drift_um_s: [drift.x, drift.y],
        residual_rms_before_um_s: before,
        residual_rms_after_um_s: after,
        parameters,
        not_determined,
        rank,
        relative_singular_values: {
            let mut v: Vec<f64> = svd.singular_values.iter().map(|s| s / s_max).collect();
            v.sort_by(|a, b| b.total_cmp(a));
            v
        },
        n_parameters: N_PARAMS,
        n_samples: samples.len(),
        evaluations: report.number_of_evaluations,
        solution: x.clone(),
        covariance: covariance.clone(),
        termination: format!("{:?}", report.termination),
    })
}

/// The force-direction error [deg] of `model` against `truth` (PHYSICS.md, "What a real rig
/// brings"): at each point of a 7 x 5 grid over `view_um` (lower-left, upper-right corners),
/// the model's largest-force currents in each of 24 directions (the patterns a bead at full
/// speed is driven with, `OptimalAllocator::max_force`) evaluated on `truth`, and the angle
/// between the force they give there and the force the model expected. One value per point
/// and direction.
pub fn force_direction_errors(
    model: &ForceModel,
    truth: &ForceModel,
    limit_a: f64,
    view_um: (Vector2<f64>, Vector2<f64>),
) -> Vec<f64> {
    let (lo, hi) = view_um;
    let mut allocator = OptimalAllocator::default();
    let mut out = Vec::with_capacity(7 * 5 * 24);
    for ix in 0..7 {
        for iy in 0..5 {
            let p = Vector2::new(
                lo.x + (hi.x - lo.x) * ix as f64 / 6.0,
                lo.y + (hi.y - lo.y) * iy as f64 / 4.0,
            );
            let map = ForceMap::at(model, p, limit_a);
            let real = ForceMap::at(truth, p, limit_a);
            for k in 0..24 {
                let a = k as f64 * std::f64::consts::TAU / 24.0;
                let best = allocator.max_force(&map, Vector2::new(a.cos(), a.sin()));
                let (want, got) = (best.force_n, real.force(&best.currents));
                out.push(got.angle(&want).to_degrees());
            }
        }
    }
    out
}

/// How well the fitted field's force directions are known, whatever its single parameters
/// are (they trade against each other, module doc): at the points and directions of
/// [`force_direction_errors`], the fitted model's largest-force currents, and the sigma [deg]
/// of the direction of the force they give, propagated from the fit's covariance to first
/// order (sigma^2 = g^T C g, g the direction's derivative by each parameter, by central
/// differences). Infinite when a parameter the direction depends on is rank-deficient.
pub fn direction_sigmas_deg(
    nominal: &Arc<dyn FieldModel>,
    pivots_m: [Vector2<f64>; 4],
    model: &ForceModel,
    fit: &FieldFit,
    limit_a: f64,
    view_um: (Vector2<f64>, Vector2<f64>),
) -> Vec<f64> {
    let (lo, hi) = view_um;
    let points: Vec<Vector2<f64>> = (0..7)
        .flat_map(|ix| {
            (0..5).map(move |iy| {
                Vector2::new(
                    lo.x + (hi.x - lo.x) * ix as f64 / 6.0,
                    lo.y + (hi.y - lo.y) * iy as f64 / 4.0,
                )
            })
        })
        .collect();
    let field_of = |x: &DVector<f64>| -> ForceModel {
        ForceModel {
            field: Arc::new(unpack(x).apply(nominal.clone(), pivots_m)),
            bead: model.bead,
        }
    };
    let fitted = field_of(&fit.solution);
    let mut allocator = OptimalAllocator::default();
    // (point, currents, direction of the fitted force).
    let mut cases = Vec::new();
    for &p in &points {
        let map = ForceMap::at(&fitted, p, limit_a);
        for k in 0..24 {
            let a = k as f64 * std::f64::consts::TAU / 24.0;
            let best = allocator.max_force(&map, Vector2::new(a.cos(), a.sin()));
            cases.push((p, best.currents, best.force_n));
        }
    }
    // The derivative of each case's force angle by each field parameter (the scale and the
    // drift do not turn a force).
    let h = 1e-3;
    let mut g = DMatrix::zeros(cases.len(), N_PARAMS);
    for q in 0..SCALE_INDEX {
        let (mut up, mut down) = (fit.solution.clone(), fit.solution.clone());
        up[q] += h;
        down[q] -= h;
        let (mu, md) = (field_of(&up), field_of(&down));
        let mut at_point = None;
        for (c, (p, currents, f0)) in cases.iter().enumerate() {
            if at_point.as_ref().is_none_or(|(q0, _, _)| q0 != p) {
                at_point = Some((
                    *p,
                    ForceMap::at(&mu, *p, limit_a),
                    ForceMap::at(&md, *p, limit_a),
                ));
            }
            let (_, map_up, map_down) = at_point.as_ref().expect("set above");
            let angle = |f: Vector2<f64>| f0.x.mul_add(f.y, -(f0.y * f.x)).atan2(f0.dot(&f));
            g[(c, q)] =
                (angle(map_up.force(currents)) - angle(map_down.force(currents))) / (2.0 * h);
        }
    }
    (0..cases.len())
        .map(|c| {
            let row = g.row(c);
            let mut var = 0.0;
            for a in 0..SCALE_INDEX {
                for b in 0..SCALE_INDEX {
                    if row[a] != 0.0 && row[b] != 0.0 {
                        var += row[a] * fit.covariance[(a, b)] * row[b];
                    }
                }
            }
            if var.is_finite() {
                var.max(0.0).sqrt().to_degrees()
            } else {
                f64::INFINITY
            }
        })
        .collect()
}

/// The `q` quantile (0..1) of `values` (nearest rank), NaN for none.
pub fn quantile(values: &[f64], q: f64) -> f64 {
    let mut v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * q).round() as usize]
}

/// One coil in the saved calibration.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CoilCalibration {
    /// `+x`, `-x`, `+y`, `-y`.
    pub name: String,
    /// Relative gain (geometric mean of the four 1).
    pub gain: f64,
    pub gain_sigma: f64,
    pub offset_x_um: f64,
    pub offset_y_um: f64,
    pub offset_x_sigma_um: f64,
    pub offset_y_sigma_um: f64,
    pub tilt_deg: f64,
    pub tilt_sigma_deg: f64,
}

/// The saved field calibration (`field_calibration.toml`): what the fit found, where from,
/// and how well; read back at start by `config::field_model`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FieldCalibrationFile {
    /// What it was fitted from (the rig, or the twin and its seed).
    pub source: String,
    /// Fitted on the digital twin.
    pub simulated: bool,
    pub n_samples: usize,
    pub residual_rms_before_um_s: f64,
    pub residual_rms_after_um_s: f64,
    /// Not applied to the field (module doc: the magnitude is the force-gain identification's).
    pub velocity_scale: f64,
    /// p95 sigma of the calibrated model's force directions over the view [deg].
    pub direction_sigma_p95_deg: f64,
    /// Parameters whose own sigma is above its limit (they trade against others; the field
    /// they make together is known to `direction_sigma_p95_deg`).
    pub not_separately_determined: Vec<String>,
    /// `[+x, -x, +y, -y]`.
    pub coil: Vec<CoilCalibration>,
}

impl FieldCalibrationFile {
    /// The file for `fit`. Refused, naming them, when the Jacobian is rank-deficient in a
    /// coil's parameter (the data leave it free), or when some are not determined on their own
    /// and the force directions they make together are known worse than
    /// `limits.direction_sigma_deg` at the 95th percentile (`direction_sigma_p95_deg`,
    /// [`direction_sigmas_deg`]).
    pub fn from_fit(
        fit: &FieldFit,
        source: &str,
        simulated: bool,
        direction_sigma_p95_deg: f64,
        limits: &FitLimits,
    ) -> Result<Self, String> {
        let coil_params = || {
            fit.parameters
                .iter()
                .filter(|p| p.name.starts_with("coil["))
        };
        let free: Vec<&str> = coil_params()
            .filter(|p| {
                p.why
                    .as_deref()
                    .is_some_and(|w| w.contains("rank-deficient"))
            })
            .map(|p| p.name.as_str())
            .collect();
        if !free.is_empty() {
            return Err(format!(
                "not saved: the data do not determine {} (the Jacobian is rank-deficient in them)",
                free.join(", ")
            ));
        }
        let loose: Vec<String> = coil_params()
            .filter(|p| !p.determined)
            .map(|p| p.name.clone())
            .collect();
        let too_loose = direction_sigma_p95_deg.is_nan()
            || direction_sigma_p95_deg > limits.direction_sigma_deg;
        if !loose.is_empty() && too_loose {
            return Err(format!(
                "not saved: the data do not determine {} on their own, and the force directions they make together are known to {direction_sigma_p95_deg:.2} deg (p95), above {} deg",
                loose.join(", "),
                limits.direction_sigma_deg
            ));
        }
        let sigma = |name: String| {
            fit.parameters
                .iter()
                .find(|p| p.name == name)
                .map_or(f64::NAN, |p| p.sigma)
        };
        Ok(FieldCalibrationFile {
            source: source.into(),
            simulated,
            n_samples: fit.n_samples,
            residual_rms_before_um_s: fit.residual_rms_before_um_s,
            residual_rms_after_um_s: fit.residual_rms_after_um_s,
            velocity_scale: fit.velocity_scale,
            direction_sigma_p95_deg,
            not_separately_determined: loose,
            coil: CoilId::ALL
                .iter()
                .map(|&c| {
                    let p = fit.params.coils[c.index()];
                    CoilCalibration {
                        name: c.name().into(),
                        gain: p.gain,
                        gain_sigma: sigma(format!("coil[{c}].gain")),
                        offset_x_um: p.offset_um[0],
                        offset_y_um: p.offset_um[1],
                        offset_x_sigma_um: sigma(format!("coil[{c}].offset_x")),
                        offset_y_sigma_um: sigma(format!("coil[{c}].offset_y")),
                        tilt_deg: p.tilt_deg,
                        tilt_sigma_deg: sigma(format!("coil[{c}].tilt")),
                    }
                })
                .collect(),
        })
    }

    /// The field parameters, checked: the four coils, each once, finite, gains positive.
    pub fn params(&self) -> Result<FieldParams, String> {
        let mut coils = [None; 4];
        for c in &self.coil {
            let id = CoilId::parse(&c.name)
                .ok_or_else(|| format!("coil name `{}` is not +x, -x, +y or -y", c.name))?;
            let values = [c.gain, c.offset_x_um, c.offset_y_um, c.tilt_deg];
            if !values.iter().all(|v| v.is_finite()) || c.gain <= 0.0 {
                return Err(format!(
                    "coil {}: gain must be positive and every value finite",
                    c.name
                ));
            }
            if coils[id.index()].is_some() {
                return Err(format!("coil {} is given twice", c.name));
            }
            coils[id.index()] = Some(CoilParams {
                gain: c.gain,
                offset_um: [c.offset_x_um, c.offset_y_um],
                tilt_deg: c.tilt_deg,
            });
        }
        let mut out = FieldParams::NOMINAL;
        for (i, c) in coils.into_iter().enumerate() {
            out.coils[i] = c.ok_or_else(|| format!("coil {} is missing", CoilId::ALL[i]))?;
        }
        Ok(out)
    }

    /// As TOML, with a header saying what it is.
    pub fn to_toml_text(&self) -> Result<String, String> {
        let body = toml::to_string(self).map_err(|e| e.to_string())?;
        Ok(format!(
            "# Field self-calibration written by `microsteer identify --field`: per-coil gain\n\
             # (relative, geometric mean 1), in-plane offset [um] and tilt about the coil's centre\n\
             # [deg] of the nominal field model, fitted to the bead's motion. Applied at start by\n\
             # [field] calibration_file / apply_calibration.\n{body}"
        ))
    }

    pub fn parse_toml(text: &str) -> Result<Self, String> {
        let file: FieldCalibrationFile = toml::from_str(text).map_err(|e| e.to_string())?;
        file.params()?;
        Ok(file)
    }
}
