//! `microsteer identify --field`: field self-calibration from the bead's motion (issue 26,
//! item 3), on the digital twin in virtual time (`experiments::field_run`): the excitation
//! through the whole loop, the fit, the per-coil parameters with their sigmas, the refused ones
//! by name, the residual before and after, and the force-direction error against the twin's
//! true plant (simulated, and said so). Saves the calibration as TOML where `[field]
//! calibration_file` points (default `field_calibration.toml` in the data directory), which
//! `config::field_model` applies at every start.
//!
//! `microsteer identify --timing` (item 2): the delay and exposure identification
//! (`LoopCore::start_timing_identification`, what `POST /api/v1/identify {"what": "timing"}`
//! runs on `serve`) on the twin in virtual time, its result beside the twin's true delay
//! (simulated, and said so), saved as `timing.toml` beside the camera calibration (read at the
//! next start at the same loop rate).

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
    /// Identify the actuation delay and the exposure from the bead's response to an
    /// open-loop excitation.
    #[arg(long)]
    timing: bool,
    /// With `--timing`: the delay the loop is told first, as a factor of the twin's true one.
    #[arg(long, default_value_t = 1.5)]
    told_delay_factor: f64,
    /// Print the whole result as JSON on stdout instead of the table.
    #[arg(long)]
    json: bool,
    /// Where to save the calibration (default: [field] calibration_file, else
    /// field_calibration.toml in the data directory; with `--timing`, timing.toml beside the
    /// camera calibration).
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
    if args.timing && args.field {
        return Err(usage("identify one thing at a time: --field or --timing"));
    }
    if !args.field && !args.timing {
        return Err(usage("say what to identify: --field or --timing"));
    }
    let config = load_config(config)?;
    if !(args.rate_hz.is_finite() && args.rate_hz > 0.0 && args.rate_hz <= 1000.0) {
        return Err(usage(format!(
            "--rate-hz must be in (0, 1000], got {}",
            args.rate_hz
        )));
    }
    if args.timing {
        return run_timing(&args, &config);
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

/// `identify --timing` on the twin.
fn run_timing(args: &IdentifyArgs, config: &microsteer::config::Config) -> anyhow::Result<()> {
    use microsteer::config::timing_file::{save, timing_path, SavedTiming};
    use microsteer::experiments::suite::{experiments, twin_core, Setup};
    let f = args.told_delay_factor;
    if !(f.is_finite() && (0.1..=10.0).contains(&f)) {
        return Err(usage(format!(
            "--told-delay-factor must be in [0.1, 10], got {f}"
        )));
    }
    let twin = Twin {
        told_delay_factor: f,
        ..if args.twin == "easy" {
            Twin::easy()
        } else {
            Twin::harder()
        }
    };
    let truth_s = twin.delay_s(args.rate_hz);
    let step = experiments()
        .into_iter()
        .find(|e| e.key == "step")
        .context("the suite's step experiment")?;
    let (mut core, _) = twin_core(
        &step,
        &Setup::best_at(args.rate_hz),
        args.seed,
        config,
        &twin,
    )
    .map_err(|e| anyhow::anyhow!("{e}"))?;
    core.start_timing_identification()
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let limit = (4.0 * config.identification.timing_duration_s * args.rate_hz).ceil() as usize + 10;
    for _ in 0..limit {
        core.tick();
        if !core.timing_running() {
            break;
        }
    }
    let info = core
        .telemetry()
        .timing_identification
        .context("the timing identification did not report")?;
    let source = format!(
        "digital twin (simulated), {} twin, seed {}, {} Hz, told {:.2} ms (x{f})",
        args.twin,
        args.seed,
        args.rate_hz,
        f * truth_s * 1e3
    );
    let saved_to = match (info.state, info.delay_s, info.exposure_s) {
        ("done", Some(delay), Some(exposure)) if !args.no_save => {
            let path = args.out.clone().unwrap_or_else(|| timing_path(config));
            save(
                &path,
                &SavedTiming::identified_now(
                    delay,
                    info.delay_interval_s.unwrap_or([delay, delay]),
                    exposure,
                    info.exposure_refused.is_none(),
                    args.rate_hz,
                ),
            )?;
            Some(path)
        }
        _ => None,
    };
    if args.json {
        let mut v = serde_json::to_value(&info)?;
        v["source"] = serde_json::json!(source);
        v["true_delay_s"] = serde_json::json!(truth_s);
        v["true_exposure_s"] = serde_json::json!(twin.exposure_s);
        v["saved_to"] = serde_json::json!(saved_to);
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        println!("timing identification on the {source}");
        match (info.delay_s, info.delay_interval_s) {
            (Some(d), Some([lo, hi])) => println!(
                "  delay    {:.2} ms (95 % {:.2}..{:.2}); the twin's true delay {:.2} ms",
                d * 1e3,
                lo * 1e3,
                hi * 1e3,
                truth_s * 1e3
            ),
            _ => println!("  no delay: {}", info.message.clone().unwrap_or_default()),
        }
        if let Some(e) = info.exposure_s {
            println!(
                "  exposure {:.2} ms{}; the twin's {:.2} ms",
                e * 1e3,
                info.exposure_refused
                    .as_ref()
                    .map_or(String::new(), |r| format!(" ({r})")),
                twin.exposure_s * 1e3
            );
        }
        if let (Some(r), Some(told)) = (info.rms_residual_um, info.rms_residual_told_um) {
            println!("  residual {r:.3} um RMS (with the told timing {told:.3} um), {} frames, {} left out", info.frames, info.left_out);
        }
        if let Some(p) = &saved_to {
            println!("  saved to {}", p.display());
        }
    }
    if info.state != "done" {
        anyhow::bail!(
            "timing identification failed: {}",
            info.message.unwrap_or_default()
        );
    }
    Ok(())
}
