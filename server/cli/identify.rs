//! `microsteer identify --field`: field self-calibration from the bead's motion (issue 26,
//! item 3), on the digital twin in virtual time (`experiments::field_run`): the excitation
//! through the whole loop, the fit, the per-coil parameters with their sigmas, the refused ones
//! by name, the residual before and after, and the force-direction error against the twin's
//! true plant (simulated, and said so). Saves the calibration as TOML where `[field]
//! calibration_file` points (default `field_calibration.toml` in the data directory), which
//! `config::field_model` applies at every start. `--timing` (item 2) is not built yet.

use std::path::PathBuf;

use anyhow::Context;
use microsteer::control::field_identification::FieldCalibrationFile;
use microsteer::experiments::field_run::{run_field_identification, FieldRunOptions};
use microsteer::experiments::suite::Twin;

use super::{load_config, usage};

#[derive(clap::Args)]
pub struct IdentifyArgs {
    /// Calibrate the field: per-coil gain, offset and tilt from the bead's motion.
    #[arg(long)]
    field: bool,
    /// Identify the actuation delay and the exposure (not built yet: exits with status 2).
    #[arg(long)]
    timing: bool,
    /// Print the whole result as JSON on stdout instead of the table.
    #[arg(long)]
    json: bool,
    /// Where to save the calibration (default: [field] calibration_file, else
    /// field_calibration.toml in the data directory).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Fit and report, save nothing.
    #[arg(long)]
    no_save: bool,
    /// The twin: `harder` (the plant differs from the model, one frame plus 5 ms of delay,
    /// blur, 4 other beads) or `easy`.
    #[arg(long, default_value = "harder", value_parser = ["harder", "easy"])]
    twin: String,
    /// The twin's seed (its plant's draws).
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// The twin's per-coil gain spread (sim.plant.coil_gain_sigma; default: the config's).
    #[arg(long)]
    coil_gain_sigma: Option<f64>,
    /// The twin's per-coil tilt spread [deg] (sim.plant.coil_tilt_sigma_deg).
    #[arg(long)]
    coil_tilt_sigma_deg: Option<f64>,
    /// The twin's per-coil offset spread per axis [um] (sim.plant.coil_offset_sigma_um).
    #[arg(long)]
    coil_offset_sigma_um: Option<f64>,
    /// The loop's rate [Hz].
    #[arg(long, default_value_t = 30.0)]
    rate_hz: f64,
    /// Excitation grid points across and up the view, `W,H`.
    #[arg(long, default_value = "3,3")]
    grid: String,
}

pub fn run(args: IdentifyArgs, config: Option<&std::path::Path>) -> anyhow::Result<()> {
    if args.timing {
        return Err(usage(
            "identify --timing (the delay and exposure identification, issue 26 item 2) is not built yet; use --field",
        ));
    }
    if !args.field {
        return Err(usage("say what to identify: --field"));
    }
    let config = load_config(config)?;
    if !(args.rate_hz.is_finite() && args.rate_hz > 0.0 && args.rate_hz <= 1000.0) {
        return Err(usage(format!(
            "--rate-hz must be in (0, 1000], got {}",
            args.rate_hz
        )));
    }
    let grid = grid_of(&args.grid)
        .filter(|[w, h]| *w >= 1 && *h >= 1 && w * h <= 100)
        .ok_or_else(|| {
            usage(format!(
                "--grid must be W,H with at least one point each way and at most 100 in all, got `{}`",
                args.grid
            ))
        })?;
    for (name, value) in [
        ("--coil-gain-sigma", args.coil_gain_sigma),
        ("--coil-tilt-sigma-deg", args.coil_tilt_sigma_deg),
        ("--coil-offset-sigma-um", args.coil_offset_sigma_um),
    ] {
        if let Some(v) = value {
            if !(v.is_finite() && v >= 0.0) {
                return Err(usage(format!("{name} must be zero or positive, got {v}")));
            }
        }
    }
    let twin = Twin {
        coil_gain_sigma: args.coil_gain_sigma,
        coil_tilt_sigma_deg: args.coil_tilt_sigma_deg,
        coil_offset_sigma_um: args.coil_offset_sigma_um,
        ..if args.twin == "easy" {
            Twin::easy()
        } else {
            Twin::harder()
        }
    };
    let settings = microsteer::control::field_excitation::ExcitationSettings {
        grid,
        ..microsteer::control::field_excitation::ExcitationSettings::for_loop(
            args.rate_hz,
            twin.delay_s(args.rate_hz) * twin.told_delay_factor,
            twin.exposure_s,
        )
    };
    let options = FieldRunOptions {
        rate_hz: args.rate_hz,
        excitation: Some(settings),
        ..FieldRunOptions::default()
    };
    let report = run_field_identification(&config, &twin, args.seed, &options)
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let source = format!(
        "digital twin (simulated), {} twin, seed {}, {} samples at {} Hz",
        args.twin,
        args.seed,
        report.samples.len(),
        args.rate_hz
    );
    let save_path = args
        .out
        .clone()
        .unwrap_or_else(|| microsteer::config::field_calibration_path(&config));
    let file = FieldCalibrationFile::from_fit(
        &report.fit,
        &source,
        true,
        report.direction_sigma_p95_deg,
        &options.limits,
    );
    if args.json {
        let mut v = serde_json::to_value(&report)?;
        v["saved_to"] = match (&file, args.no_save) {
            (Ok(_), false) => serde_json::json!(save_path.display().to_string()),
            _ => serde_json::Value::Null,
        };
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        print_table(&report);
    }
    let file = file.map_err(|e| anyhow::anyhow!("{e}"))?;
    if !args.no_save {
        let text = file.to_toml_text().map_err(|e| anyhow::anyhow!("{e}"))?;
        if let Some(dir) = save_path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        }
        std::fs::write(&save_path, text)
            .with_context(|| format!("writing {}", save_path.display()))?;
        if !args.json {
            println!(
                "saved {} (applied to the field model at every start unless field.apply_calibration = false)",
                save_path.display()
            );
        }
    }
    Ok(())
}

fn print_table(r: &microsteer::experiments::field_run::FieldRunReport) {
    let f = &r.fit;
    println!(
        "field self-calibration on the digital twin (SIMULATED), seed {}, {} Hz: {} samples ({} pulses dropped) in {:.1} s simulated, {} ticks",
        r.seed, r.rate_hz, f.n_samples, r.dropped, r.duration_s, r.ticks
    );
    println!(
        "velocity residual RMS: {:.2} um/s with the nominal field, {:.2} um/s fitted ({} evaluations, {})",
        f.residual_rms_before_um_s, f.residual_rms_after_um_s, f.evaluations, f.termination
    );
    println!("Jacobian rank {} of {}", f.rank, f.n_parameters);
    println!(
        "{:<22} {:>12} {:>10}  {:<5} truth (simulated)",
        "parameter", "value", "sigma", "unit"
    );
    for p in &f.parameters {
        let truth = truth_of(r, &p.name)
            .map(|t| format!("{t:.4}"))
            .unwrap_or_default();
        let flag = if p.determined {
            String::new()
        } else {
            format!("  NOT DETERMINED: {}", p.why.clone().unwrap_or_default())
        };
        println!(
            "{:<22} {:>12.4} {:>10.4}  {:<5} {}{}",
            p.name, p.value, p.sigma, p.unit, truth, flag
        );
    }
    if f.not_determined.is_empty() {
        println!("every parameter is determined");
    } else {
        println!(
            "not determined on their own: {}",
            f.not_determined.join(", ")
        );
    }
    println!(
        "the calibrated model's force directions are known to {:.2} deg (p95 over the view, from the covariance)",
        r.direction_sigma_p95_deg
    );
    println!(
        "against the twin's true plant (simulated): worst gain error {:.2} %, offset {:.0} um, tilt {:.3} deg",
        r.max_gain_error * 100.0,
        r.max_offset_error_um,
        r.max_tilt_error_deg
    );
    println!(
        "force-direction error over the view (simulated): p95 {:.2} deg nominal -> {:.2} deg calibrated (median {:.2} -> {:.2})",
        r.direction_error_p95_before_deg,
        r.direction_error_p95_after_deg,
        r.direction_error_median_before_deg,
        r.direction_error_median_after_deg
    );
}

/// The twin's true value of a fitted parameter, where it has one.
fn truth_of(r: &microsteer::experiments::field_run::FieldRunReport, name: &str) -> Option<f64> {
    let coil = r
        .truth
        .iter()
        .find(|t| name.starts_with(&format!("coil[{}]", t.name)))?;
    match name.rsplit('.').next()? {
        "gain" => Some(coil.true_gain),
        "offset_x" => Some(coil.true_offset_um[0]),
        "offset_y" => Some(coil.true_offset_um[1]),
        "tilt" => Some(coil.true_tilt_deg),
        _ => None,
    }
}

/// `W,H` as two counts.
fn grid_of(text: &str) -> Option<[usize; 2]> {
    let (w, h) = text.split_once(',')?;
    Some([w.trim().parse().ok()?, h.trim().parse().ok()?])
}
