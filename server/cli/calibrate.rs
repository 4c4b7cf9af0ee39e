//! `microsteer calibrate`: the camera transform from an image of the marker plate and two
//! clicks, saved to `calibration.file` (or `--out`).

use std::path::{Path, PathBuf};

use microsteer::vision::marker_calibration;
use nalgebra::Vector2;

use super::{load_config, parse, usage};

#[derive(clap::Args)]
pub struct CalibrateArgs {
    /// Image of the marker plate (e.g. from `render --scene marker-plate`).
    #[arg(long)]
    image: PathBuf,
    /// The click on the centre dot, X,Y [px].
    #[arg(long, value_parser = parse::point_px)]
    centre_px: [f64; 2],
    /// The click on the dot to the right of the centre, X,Y [px].
    #[arg(long, value_parser = parse::point_px)]
    right_px: [f64; 2],
    /// Write here instead of calibration.file.
    #[arg(long)]
    out: Option<PathBuf>,
}

pub fn run(args: CalibrateArgs, config: Option<&Path>) -> anyhow::Result<()> {
    let config = load_config(config)?;
    let frame = microsteer::rig::image_file::read_image(&args.image.to_string_lossy())
        .map_err(|e| usage(e.to_string()))?;
    let calibration = marker_calibration::calibrate(
        &frame,
        Vector2::from(args.centre_px),
        Vector2::from(args.right_px),
        &config.calibration,
        &config.tracker,
        config.camera.nominal_um_per_px,
    )
    .map_err(|e| usage(e.to_string()))?;
    let path = args
        .out
        .unwrap_or_else(|| microsteer::config::calibration_file::calibration_path(&config));
    microsteer::config::calibration_file::save(&path, &calibration)?;
    let t = calibration.transform;
    println!(
        "rig origin at ({:.3}, {:.3}) px, rotation {:.4} deg, scale {:.5} um/px, from {} dots (rms {:.3} px); wrote {}",
        t.origin_px[0],
        t.origin_px[1],
        t.rotation_rad.to_degrees(),
        t.um_per_px,
        calibration.dots_used,
        calibration.residual_rms_px,
        path.display()
    );
    Ok(())
}
