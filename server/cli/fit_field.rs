//! `microsteer field-samples` (samples of the thick-solenoid model, as CSV) and
//! `microsteer fit-field` (a Poly55 model fitted to such samples, as TOML).

use std::path::{Path, PathBuf};

use anyhow::Context;
use microsteer::physics::{poly55, CoilGeometry, SolenoidField};

use super::{load_config, usage};

#[derive(clap::Args)]
pub struct FitFieldArgs {
    /// CSV with columns x_um,y_um,coil,bx_mt,by_mt (optionally current_a).
    #[arg(long)]
    samples: PathBuf,
    /// Coefficient file to write; point field.poly55_file at it.
    #[arg(long)]
    out: PathBuf,
}

#[derive(clap::Args)]
pub struct FieldSamplesArgs {
    #[arg(long)]
    out: PathBuf,
    /// Samples cover |x|, |y| <= this [um].
    #[arg(long, allow_hyphen_values = true, default_value_t = 1500.0)]
    half_extent_um: f64,
    /// Sample spacing [um].
    #[arg(long, allow_hyphen_values = true, default_value_t = 150.0)]
    spacing_um: f64,
}

pub fn run_samples(args: FieldSamplesArgs, config: Option<&Path>) -> anyhow::Result<()> {
    let config = load_config(config)?;
    let FieldSamplesArgs {
        out,
        half_extent_um,
        spacing_um,
    } = args;
    if !(spacing_um.is_finite() && spacing_um > 0.0) {
        return Err(usage(format!(
            "--spacing-um must be positive, got {spacing_um}"
        )));
    }
    let limit = config.rig.reservoir_width_um * 0.5;
    if !(half_extent_um.is_finite() && half_extent_um > 0.0 && half_extent_um <= limit) {
        return Err(usage(format!(
            "--half-extent-um must be between 0 and the reservoir half width {limit}, got {half_extent_um}"
        )));
    }
    let model = SolenoidField::new(
        CoilGeometry::from_config(&config.coils),
        config.field.radial_filaments,
        config.field.axial_filaments,
    );
    let csv = poly55::samples_csv(&model, half_extent_um, spacing_um);
    std::fs::write(&out, csv).with_context(|| format!("writing {}", out.display()))?;
    println!("wrote {}", out.display());
    Ok(())
}

pub fn run(args: FitFieldArgs) -> anyhow::Result<()> {
    let (samples, out) = (&args.samples, &args.out);
    let text = std::fs::read_to_string(samples)
        .map_err(|e| usage(format!("cannot read {}: {e}", samples.display())))?;
    let rows = poly55::parse_samples_csv(&text)
        .map_err(|e| usage(format!("{}: {e}", samples.display())))?;
    let file = poly55::fit(&rows, &samples.display().to_string())
        .map_err(|e| usage(format!("{}: {e}", samples.display())))?;
    let mut text = String::from(
        "# Poly55 field model written by `microsteer fit-field`.\n\
         # B per ampere [mT/A] of each coil as a 5th-order polynomial in x, y [mm] (rig frame),\n\
         # monomials in Matlab's poly55 order: p00 p10 p01 p20 p11 p02 p30 p21 p12 p03 p40 p31\n\
         # p22 p13 p04 p50 p41 p32 p23 p14 p05. Use it with [field] model = \"poly55\".\n",
    );
    text.push_str(&toml::to_string(&file)?);
    std::fs::write(out, text).with_context(|| format!("writing {}", out.display()))?;
    for coil in &file.coil {
        println!(
            "coil {}: rms residual Bx {:.3e}, By {:.3e} mT/A",
            coil.name, coil.rms_residual_mt_per_a[0], coil.rms_residual_mt_per_a[1]
        );
    }
    println!("wrote {} from {}", out.display(), file.source);
    Ok(())
}
