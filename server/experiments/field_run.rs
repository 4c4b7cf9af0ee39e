//! Field self-calibration on the twin (issue 26, item 3), simulated: the whole loop in virtual
//! time as every suite run has it ([`super::runner`]: rendered frames, the real tracker, the
//! estimator, the controller, the marker-plate calibration, the bead selected by a click),
//! driven through the excitation of `control::field_excitation` (holds to each grid point,
//! then currents in place of the controller's demand), the tracker's measurements turned into
//! velocity samples, the fit of `control::field_identification`, and the fit checked against
//! the twin's own seeded plant (`config::plant_draws`, never the fit's own figures).

use std::sync::Arc;

use nalgebra::Vector2;
use serde::Serialize;

use super::runner::{apply, calibrate, overrides, select_bead_at, SuiteError};
use super::setups::Setup;
use super::twin::Twin;
use crate::config::Config;
use crate::control::field_excitation::{
    excitation_schedule, ExcitationAction, ExcitationRun, ExcitationSettings,
};
use crate::control::field_identification::{
    direction_sigmas_deg, fit_field, force_direction_errors, quantile, FieldFit, FitLimits,
    VelocitySample,
};
use crate::control::Mode;
use crate::physics::{BeadModel, CoilId, ForceModel};
use crate::rig::VirtualClock;

/// How the run is made.
#[derive(Clone, Debug)]
pub struct FieldRunOptions {
    /// The loop's rate [Hz]. Default 30.
    pub rate_hz: f64,
    /// The excitation; `None`: [`ExcitationSettings::for_loop`] at the run's timing.
    pub excitation: Option<ExcitationSettings>,
    pub limits: FitLimits,
}

impl Default for FieldRunOptions {
    fn default() -> Self {
        FieldRunOptions {
            rate_hz: 30.0,
            excitation: None,
            limits: FitLimits::default(),
        }
    }
}

/// The twin's true per-coil deviation and the fit's error against it.
#[derive(Clone, Debug, Serialize)]
pub struct CoilTruth {
    pub name: &'static str,
    /// The twin's drawn gain over the four drawn gains' geometric mean (what the fit can see).
    pub true_gain: f64,
    pub true_offset_um: [f64; 2],
    pub true_tilt_deg: f64,
    /// |fitted / true - 1|.
    pub gain_error: f64,
    /// Largest component of fitted minus true [um].
    pub offset_error_um: f64,
    /// |fitted - true| [deg].
    pub tilt_error_deg: f64,
}

/// A field self-calibration run on the twin: samples, fit, and the truth (simulated).
#[derive(Clone, Debug, Serialize)]
pub struct FieldRunReport {
    /// Always true: the twin.
    pub simulated: bool,
    pub seed: u64,
    pub rate_hz: f64,
    /// Simulated time the excitation took [s].
    pub duration_s: f64,
    pub ticks: usize,
    pub settings: ExcitationSettings,
    pub samples: Vec<VelocitySample>,
    /// Pulses that gave no sample.
    pub dropped: usize,
    pub fit: FieldFit,
    pub truth: Vec<CoilTruth>,
    /// Worst coil's errors.
    pub max_gain_error: f64,
    pub max_offset_error_um: f64,
    pub max_tilt_error_deg: f64,
    /// Force-direction error over the view against the twin's true plant, nominal model and
    /// calibrated model [deg] (`force_direction_errors`).
    pub direction_error_p95_before_deg: f64,
    pub direction_error_p95_after_deg: f64,
    pub direction_error_median_before_deg: f64,
    pub direction_error_median_after_deg: f64,
    /// p95 over the view of the calibrated model's force-direction sigma, from the fit's
    /// covariance [deg] (`direction_sigmas_deg`).
    pub direction_sigma_p95_deg: f64,
    /// What the view is [um]: lower-left and upper-right.
    pub view_um: [[f64; 2]; 2],
}

/// Run the field self-calibration on `twin` with `seed` over `base` (module doc).
pub fn run_field_identification(
    base: &Config,
    twin: &Twin,
    seed: u64,
    options: &FieldRunOptions,
) -> Result<FieldRunReport, SuiteError> {
    let fail = |message: String| SuiteError::Run {
        experiment: "identify_field",
        setup: "best",
        message,
    };
    let setup = Setup::best_at(options.rate_hz);
    let mut config = apply(base, overrides(&setup, seed, base, twin))?;
    // The controller holds with the nominal model (a calibration saved earlier, perhaps from
    // another plant, plays no part), and the fit starts from it.
    config.field.apply_calibration = false;
    config.sim.start_x_um = 0.0;
    config.sim.start_y_um = 0.0;
    let (rig, sim) = crate::rig::build_twin(&config, Box::new(VirtualClock::new()))?;
    let mut core = crate::runtime::LoopCore::new(config.clone(), rig)?;
    calibrate(&mut core, &sim).map_err(fail)?;
    select_bead_at(&mut core, Vector2::zeros()).map_err(fail)?;
    for _ in 0..(0.5 * options.rate_hz).ceil() as usize {
        core.tick();
    }
    let settings = options.excitation.unwrap_or_else(|| {
        ExcitationSettings::for_loop(
            options.rate_hz,
            config.estimator.actuation_delay_s,
            config.estimator.exposure_s,
        )
    });
    let (lo, hi) = core
        .transform()
        .field_of_view_um(config.camera.width_px, config.camera.height_px);
    let limit_a = config.coils.max_current_a;
    let schedule =
        excitation_schedule((lo, hi), limit_a, &settings).map_err(|e| fail(e.to_string()))?;
    // A bound on the ticks: every step's hold timeout and windows, three times over.
    let per_step_s = settings.arrive_timeout_s + 2.0 * (settings.settle_s + settings.window_s);
    let max_ticks = (3.0 * per_step_s * schedule.len() as f64 * options.rate_hz).ceil() as usize;
    let mut run = ExcitationRun::new(schedule, settings);
    core.set_target(Some(Vector2::zeros()))
        .map_err(|e| fail(e.to_string()))?;
    core.set_mode(Mode::Hold).map_err(|e| fail(e.to_string()))?;
    let mut target = Vector2::zeros();
    let t0 = core.telemetry().time_s;
    let mut ticks = 0;
    let outcome = loop {
        if ticks >= max_ticks {
            break Err(fail(format!(
                "the excitation did not finish in {max_ticks} ticks ({:?} steps done)",
                run.progress()
            )));
        }
        let out = core.tick();
        ticks += 1;
        if let Some(f) = out.telemetry.faults.first() {
            break Err(fail(format!("{:?}: {}", f.kind, f.message)));
        }
        match run.update(out.telemetry.time_s, core.measured_position_um()) {
            ExcitationAction::Done => break Ok(out.telemetry.time_s - t0),
            ExcitationAction::HoldAt(p) => {
                core.set_excitation(None).map_err(|e| fail(e.to_string()))?;
                if p != target {
                    core.set_target(Some(p)).map_err(|e| fail(e.to_string()))?;
                    target = p;
                }
            }
            ExcitationAction::Apply(c) => {
                core.set_excitation(Some(c))
                    .map_err(|e| fail(e.to_string()))?;
            }
        }
    };
    let _ = core.set_excitation(None);
    core.shutdown();
    let duration_s = outcome?;

    let nominal = crate::config::nominal_field_model(&config)?;
    let pivots = crate::config::coil_pivots_m(&config);
    let bead = BeadModel::new(&config.particle, &config.water, config.particle.diameter_um);
    let samples = run.samples().to_vec();
    let fit = fit_field(nominal.clone(), pivots, &bead, &samples, &options.limits)
        .map_err(|e| fail(e.to_string()))?;

    // The truth: the twin's own seeded draws.
    let draws = crate::config::plant_draws(&config);
    let geometric_mean = draws.gains.iter().map(|g| g.ln()).sum::<f64>() / 4.0;
    let truth: Vec<CoilTruth> = CoilId::ALL
        .iter()
        .map(|&c| {
            let i = c.index();
            let fitted = fit.params.coils[i];
            let true_gain = draws.gains[i] / geometric_mean.exp();
            let true_offset_um = [draws.offsets_m[i].x * 1e6, draws.offsets_m[i].y * 1e6];
            let true_tilt_deg = draws.tilts_rad[i].to_degrees();
            CoilTruth {
                name: c.name(),
                true_gain,
                true_offset_um,
                true_tilt_deg,
                gain_error: (fitted.gain / true_gain - 1.0).abs(),
                offset_error_um: (fitted.offset_um[0] - true_offset_um[0])
                    .abs()
                    .max((fitted.offset_um[1] - true_offset_um[1]).abs()),
                tilt_error_deg: (fitted.tilt_deg - true_tilt_deg).abs(),
            }
        })
        .collect();
    let worst = |f: fn(&CoilTruth) -> f64| truth.iter().map(f).fold(0.0, f64::max);

    let (plant, plant_field) = crate::config::plant(&config)?;
    let truth_model = ForceModel::new(plant_field, &plant.particle, &plant.water);
    let nominal_model = ForceModel::new(nominal.clone(), &config.particle, &config.water);
    let calibrated_model = ForceModel::new(
        Arc::new(fit.params.apply(nominal.clone(), pivots)),
        &config.particle,
        &config.water,
    );
    let direction_sigma_p95_deg = quantile(
        &direction_sigmas_deg(&nominal, pivots, &nominal_model, &fit, limit_a, (lo, hi)),
        0.95,
    );
    let before = force_direction_errors(&nominal_model, &truth_model, limit_a, (lo, hi));
    let after = force_direction_errors(&calibrated_model, &truth_model, limit_a, (lo, hi));
    Ok(FieldRunReport {
        simulated: true,
        seed,
        rate_hz: options.rate_hz,
        duration_s,
        ticks,
        settings,
        dropped: run.dropped(),
        samples,
        max_gain_error: worst(|t| t.gain_error),
        max_offset_error_um: worst(|t| t.offset_error_um),
        max_tilt_error_deg: worst(|t| t.tilt_error_deg),
        truth,
        fit,
        direction_error_p95_before_deg: quantile(&before, 0.95),
        direction_error_p95_after_deg: quantile(&after, 0.95),
        direction_error_median_before_deg: quantile(&before, 0.5),
        direction_error_median_after_deg: quantile(&after, 0.5),
        direction_sigma_p95_deg,
        view_um: [[lo.x, lo.y], [hi.x, hi.y]],
    })
}
