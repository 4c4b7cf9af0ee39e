//! Field self-calibration from the bead's motion (issue 26, item 3): the fit on synthetic
//! samples of a known plant, its refusals by name, the saved file applied at start, and the
//! whole run on the twin against the twin's own seeded draws (simulated).

use std::sync::Arc;

use microsteer::config::Config;
use microsteer::control::field_excitation::{excitation_schedule, ExcitationSettings};
use microsteer::control::field_identification::{
    fit_field, force_direction_errors, quantile, FieldCalibrationFile, FieldFit, FitLimits,
    VelocitySample,
};
use microsteer::physics::{BeadModel, FieldModel, ForceModel};
use nalgebra::Vector2;
use rand::{Rng, SeedableRng};

/// About the view of the default camera [um].
fn view() -> (Vector2<f64>, Vector2<f64>) {
    (Vector2::new(-1198.0, -898.6), Vector2::new(1198.0, 898.6))
}

/// A plant of `config`: its own seeded per-coil draws (`config::plant`) with these spreads.
fn plant_config(seed: u64) -> Config {
    let mut c = Config::default();
    c.field.apply_calibration = false;
    c.sim.seed = seed;
    c.sim.plant.coil_gain_sigma = 0.02;
    c.sim.plant.coil_tilt_sigma_deg = 1.5;
    c.sim.plant.coil_offset_sigma_um = 500.0;
    c
}

/// Samples of the schedule's currents at its points, each moved by up to `jitter_um`, moving
/// as `truth` says (velocity times `k`), with normal noise of `noise_um_s` per component.
fn synthetic_samples(
    config: &Config,
    truth: &ForceModel,
    noise_um_s: f64,
    grid: [usize; 2],
    seed: u64,
) -> Vec<VelocitySample> {
    let settings = ExcitationSettings {
        grid,
        ..ExcitationSettings::for_loop(30.0, 0.038, 0.01)
    };
    let schedule = excitation_schedule(view(), config.coils.max_current_a, &settings).unwrap();
    let mut rng = rand_xoshiro::Xoshiro256PlusPlus::seed_from_u64(seed);
    schedule
        .iter()
        .map(|step| {
            let p = step.position_um
                + Vector2::new(rng.random_range(-40.0..40.0), rng.random_range(-40.0..40.0));
            let v = truth.evaluate(p * 1e-6, &step.currents).velocity_m_s * 1e6;
            let mut n = || -> f64 { rng.sample::<f64, _>(rand_distr::StandardNormal) * noise_um_s };
            VelocitySample {
                position_um: [p.x, p.y],
                currents_a: step.currents.0,
                velocity_um_s: [v.x + n(), v.y + n()],
                sigma_um_s: noise_um_s.max(1e-3),
            }
        })
        .collect()
}

fn fit_of(config: &Config, samples: &[VelocitySample]) -> FieldFit {
    let nominal = microsteer::config::nominal_field_model(config).unwrap();
    let bead = BeadModel::new(&config.particle, &config.water, config.particle.diameter_um);
    fit_field(
        nominal,
        microsteer::config::coil_pivots_m(config),
        &bead,
        samples,
        &FitLimits::default(),
    )
    .unwrap()
}

/// The plant's draws as the fit sees them: gains over their geometric mean, offsets [um],
/// tilts [deg].
fn truth_of(config: &Config) -> ([f64; 4], [[f64; 2]; 4], [f64; 4]) {
    let d = microsteer::config::plant_draws(config);
    let mean = (d.gains.iter().map(|g| g.ln()).sum::<f64>() / 4.0).exp();
    (
        d.gains.map(|g| g / mean),
        d.offsets_m.map(|o| [o.x * 1e6, o.y * 1e6]),
        d.tilts_rad.map(f64::to_degrees),
    )
}

fn p95_direction_error(config: &Config, model: Arc<dyn FieldModel>) -> f64 {
    let (plant, field) = microsteer::config::plant(config).unwrap();
    let truth = ForceModel::new(field, &plant.particle, &plant.water);
    let model = ForceModel::new(model, &config.particle, &config.water);
    quantile(
        &force_direction_errors(&model, &truth, config.coils.max_current_a, view()),
        0.95,
    )
}

fn calibrated_field(config: &Config, fit: &FieldFit) -> Arc<dyn FieldModel> {
    Arc::new(fit.params.apply(
        microsteer::config::nominal_field_model(config).unwrap(),
        microsteer::config::coil_pivots_m(config),
    ))
}

/// Noiseless samples of a plant that differs from the model only per coil (the bead as the
/// model has it, any overall scale): the fit finds the plant's own parameters, and a velocity
/// scale of the field scale squared.
#[test]
fn the_fit_recovers_a_known_plants_coils_without_noise() {
    let mut c = plant_config(3);
    c.sim.plant.field_scale_error = -0.05;
    let (_, field) = microsteer::config::plant(&c).unwrap();
    let truth = ForceModel::new(field, &c.particle, &c.water);
    let samples = synthetic_samples(&c, &truth, 0.0, [3, 3], 1);
    let fit = fit_of(&c, &samples);
    let (gains, offsets, tilts) = truth_of(&c);
    for i in 0..4 {
        let p = fit.params.coils[i];
        assert!(
            (p.gain / gains[i] - 1.0).abs() < 1e-3,
            "{i}: {p:?} vs {}",
            gains[i]
        );
        for a in 0..2 {
            assert!(
                (p.offset_um[a] - offsets[i][a]).abs() < 5.0,
                "{i}: {p:?} vs {:?}",
                offsets[i]
            );
        }
        assert!(
            (p.tilt_deg - tilts[i]).abs() < 0.02,
            "{i}: {p:?} vs {}",
            tilts[i]
        );
    }
    assert!(fit.residual_rms_after_um_s < 0.05, "{fit:?}");
    assert!(fit.residual_rms_before_um_s > 20.0 * fit.residual_rms_after_um_s.max(0.1));
    // Saturation aside, the force goes as the field squared.
    assert!(
        (fit.velocity_scale - 0.95f64.powi(2)).abs() < 0.02,
        "{}",
        fit.velocity_scale
    );
    assert!(p95_direction_error(&c, calibrated_field(&c, &fit)) < 0.05);
}

/// With noise of 2 um/s per component (a bead at 100-300 um/s), the fit's errors are those its
/// covariance says (within 4 sigma), and the force-direction error falls to the goal's 1 deg.
#[test]
fn with_noise_the_fit_is_as_good_as_its_covariance_says() {
    let c = plant_config(5);
    let (plant, field) = microsteer::config::plant(&c).unwrap();
    let truth = ForceModel::new(field, &plant.particle, &plant.water);
    let samples = synthetic_samples(&c, &truth, 2.0, [3, 3], 2);
    let fit = fit_of(&c, &samples);
    let (gains, offsets, tilts) = truth_of(&c);
    let sigma = |name: String| {
        fit.parameters
            .iter()
            .find(|p| p.name == name)
            .unwrap()
            .sigma
    };
    for (i, coil) in ["+x", "-x", "+y", "-y"].iter().enumerate() {
        let p = fit.params.coils[i];
        let s = sigma(format!("coil[{coil}].gain"));
        assert!(
            (p.gain - gains[i]).abs() < 4.0 * s,
            "{coil} gain {} vs {} (sigma {s})",
            p.gain,
            gains[i]
        );
        for (a, axis) in ["x", "y"].iter().enumerate() {
            let s = sigma(format!("coil[{coil}].offset_{axis}"));
            assert!(
                (p.offset_um[a] - offsets[i][a]).abs() < 4.0 * s,
                "{coil} offset_{axis} {} vs {} (sigma {s})",
                p.offset_um[a],
                offsets[i][a]
            );
        }
        let s = sigma(format!("coil[{coil}].tilt"));
        assert!(
            (p.tilt_deg - tilts[i]).abs() < 4.0 * s,
            "{coil} tilt {} vs {} (sigma {s})",
            p.tilt_deg,
            tilts[i]
        );
    }
    let before = p95_direction_error(&c, microsteer::config::nominal_field_model(&c).unwrap());
    let after = p95_direction_error(&c, calibrated_field(&c, &fit));
    eprintln!(
        "synthetic, noise 2 um/s: p95 {before:.2} -> {after:.2} deg; {:?}",
        fit.not_determined
    );
    assert!(before > 3.0 && after <= 1.0, "p95 {before} -> {after} deg");
}

/// One position only: the offsets and tilts of a coil are not told apart (the field's shape
/// over the view is what separates them), and the fit says which by name.
#[test]
fn samples_from_one_position_are_refused_by_name() {
    let c = plant_config(5);
    let (plant, field) = microsteer::config::plant(&c).unwrap();
    let truth = ForceModel::new(field, &plant.particle, &plant.water);
    let mut samples = synthetic_samples(&c, &truth, 1.0, [1, 1], 3);
    for s in &mut samples {
        s.position_um = [0.0, 0.0];
    }
    let fit = fit_of(&c, &samples);
    assert!(fit.rank < fit.n_parameters, "rank {}", fit.rank);
    for name in ["coil[+x].offset_x", "coil[-y].offset_y", "coil[+y].tilt"] {
        assert!(
            fit.not_determined.iter().any(|n| n == name),
            "{name}: {:?}",
            fit.not_determined
        );
    }
    let refused =
        FieldCalibrationFile::from_fit(&fit, "test", true, 0.0, &FitLimits::default()).unwrap_err();
    assert!(refused.contains("coil[-y].offset_y"), "{refused}");
}

/// A coil never driven: its gain, offsets and tilt are refused, and named.
#[test]
fn a_coil_never_driven_is_refused_by_name() {
    let c = plant_config(5);
    let (plant, field) = microsteer::config::plant(&c).unwrap();
    let truth = ForceModel::new(field, &plant.particle, &plant.water);
    let samples: Vec<VelocitySample> = synthetic_samples(&c, &truth, 1.0, [3, 3], 4)
        .into_iter()
        .filter(|s| s.currents_a[3] == 0.0)
        .collect();
    let fit = fit_of(&c, &samples);
    let why = |name: &str| {
        let p = fit.parameters.iter().find(|p| p.name == name).unwrap();
        (p.determined, p.why.clone().unwrap_or_default())
    };
    // Its three parameters, and the gains' common scale against the velocity scale, are
    // directions the data leave free: four singular values at rounding level.
    assert_eq!(
        fit.rank,
        fit.n_parameters - 4,
        "{:?}",
        fit.relative_singular_values
    );
    for name in [
        "coil[-y].offset_x",
        "coil[-y].offset_y",
        "coil[-y].tilt",
        "coil[-y].gain",
    ] {
        assert!(
            fit.not_determined.iter().any(|n| n == name),
            "{name}: {:?}",
            fit.not_determined
        );
        assert!(
            why(name).1.contains("rank-deficient"),
            "{name}: {:?}",
            why(name)
        );
    }
    // The driven coils' placement is not in that null space (its sigma may still be large).
    for name in ["coil[+x].offset_x", "coil[-x].tilt", "coil[+y].offset_y"] {
        assert!(
            !why(name).1.contains("rank-deficient"),
            "{name}: {:?}",
            why(name)
        );
    }
}

/// The saved file is applied at start: `config::field_model` is the nominal model with the
/// file's per-coil parameters (checked against `MismatchedField` built here from the same
/// numbers), `apply_calibration = false` keeps the nominal model, the twin's plant never takes
/// it, and a broken file is an error naming it.
#[test]
fn a_saved_calibration_is_applied_by_the_field_model() {
    let c = plant_config(5);
    let (plant, field) = microsteer::config::plant(&c).unwrap();
    let truth = ForceModel::new(field, &plant.particle, &plant.water);
    let fit = fit_of(&c, &synthetic_samples(&c, &truth, 0.5, [3, 3], 6));
    let file =
        FieldCalibrationFile::from_fit(&fit, "test", true, 0.0, &FitLimits::default()).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("field_calibration.toml");
    std::fs::write(&path, file.to_toml_text().unwrap()).unwrap();
    let mut c = Config::default();
    c.field.calibration_file = path.display().to_string();
    assert_eq!(microsteer::config::field_calibration_path(&c), path);
    let applied = microsteer::config::field_model(&c).unwrap();
    let expected = fit.params.apply(
        microsteer::config::nominal_field_model(&c).unwrap(),
        microsteer::config::coil_pivots_m(&c),
    );
    let nominal = microsteer::config::nominal_field_model(&c).unwrap();
    let p = Vector2::new(4e-4, -3e-4);
    for i in 0..4 {
        let (a, e, n) = (
            applied.coil_fields(p)[i],
            expected.coil_fields(p)[i],
            nominal.coil_fields(p)[i],
        );
        assert!((a.b - e.b).norm() < 1e-6 * e.b.norm(), "{i}");
        assert!(
            (a.b - n.b).norm() > 1e-4 * n.b.norm(),
            "{i}: the calibration changes the field"
        );
    }
    // The twin's plant stays the nominal field with its own draws.
    let (_, plant_field) = microsteer::config::plant(&c).unwrap();
    assert!((plant_field.coil_fields(p)[0].b - nominal.coil_fields(p)[0].b).norm() < 1e-12);
    c.field.apply_calibration = false;
    let off = microsteer::config::field_model(&c).unwrap();
    assert!((off.coil_fields(p)[0].b - nominal.coil_fields(p)[0].b).norm() < 1e-15);
    c.field.apply_calibration = true;
    std::fs::write(&path, "coil = 3\n").unwrap();
    let err = microsteer::config::field_model(&c)
        .err()
        .unwrap()
        .to_string();
    assert!(err.contains("field_calibration.toml"), "{err}");
}

/// The whole run on the twin (simulated): the harder twin with per-coil spreads (gains 2 %,
/// tilts 1.5 deg, offsets 500 um per axis), excited on a 2 x 2 grid to keep the run short; the
/// fit checked against the twin's own seeded draws. Asserts what is achieved: the force-direction
/// error over the view falls from several degrees to the goal's 1 deg or less, and every single
/// parameter's error is within 4 sigma of its own covariance (single parameters are not
/// determined to the 1 % / 100 um / 0.3 deg from a 2 mm view: they trade against each
/// other, and the fit says so by name). `make identify-field` runs the 3 x 3 grid over seeds.
#[test]
fn on_the_twin_the_calibration_brings_the_force_direction_error_under_a_degree() {
    use microsteer::experiments::field_run::{run_field_identification, FieldRunOptions};
    use microsteer::experiments::suite::Twin;
    let twin = Twin {
        coil_gain_sigma: Some(0.02),
        coil_tilt_sigma_deg: Some(1.5),
        coil_offset_sigma_um: Some(500.0),
        ..Twin::harder()
    };
    let settings = ExcitationSettings {
        grid: [2, 2],
        ..ExcitationSettings::for_loop(30.0, twin.delay_s(30.0), twin.exposure_s)
    };
    let options = FieldRunOptions {
        excitation: Some(settings),
        ..FieldRunOptions::default()
    };
    let r = run_field_identification(&Config::default(), &twin, 1, &options).unwrap();
    eprintln!(
        "twin seed 1 (simulated): {} samples, residual {:.2} -> {:.2} um/s, p95 {:.2} -> {:.2} deg (sigma {:.2}), worst gain {:.2} %, offset {:.0} um, tilt {:.2} deg",
        r.samples.len(),
        r.fit.residual_rms_before_um_s,
        r.fit.residual_rms_after_um_s,
        r.direction_error_p95_before_deg,
        r.direction_error_p95_after_deg,
        r.direction_sigma_p95_deg,
        r.max_gain_error * 100.0,
        r.max_offset_error_um,
        r.max_tilt_error_deg
    );
    assert!(r.simulated);
    assert_eq!(r.samples.len() + r.dropped, 4 * 20);
    assert!(r.samples.len() >= 70, "{} samples", r.samples.len());
    assert!(r.fit.residual_rms_after_um_s < 0.5 * r.fit.residual_rms_before_um_s);
    assert!(
        r.direction_error_p95_before_deg > 3.0,
        "{}",
        r.direction_error_p95_before_deg
    );
    assert!(
        r.direction_error_p95_after_deg <= 1.0,
        "{}",
        r.direction_error_p95_after_deg
    );
    for t in &r.truth {
        let sigma = |what: &str| {
            r.fit
                .parameters
                .iter()
                .find(|p| p.name == format!("coil[{}].{what}", t.name))
                .unwrap()
                .sigma
        };
        assert!(t.gain_error * t.true_gain < 4.0 * sigma("gain"), "{t:?}");
        assert!(
            t.offset_error_um < 4.0 * sigma("offset_x").max(sigma("offset_y")),
            "{t:?}"
        );
        assert!(t.tilt_error_deg < 4.0 * sigma("tilt"), "{t:?}");
    }
}
