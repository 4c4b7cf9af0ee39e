//! Camera-to-rig calibration from the marker plate (thesis appendix "Markers"), its file, and
//! the transform everything else uses.
//!
//! The plate replaces the reservoir; its centre dot marks the rig origin and another dot lies
//! `calibration.dot_spacing_um` to its right (more to its left, above and below). The
//! operator clicks the centre dot and the dot to its right:
//!
//! 1. Each click is refined to its dot's centre: the dark blobs in a ROI around the click
//!    ([`super::refined_tracker`]'s ROI search), the one nearest the click, fitted by the
//!    subpixel disc-edge fit ([`super::disc_fit`]). A click farther than
//!    `calibration.click_tolerance_px` from any dot's centre is an error, as are two clicks
//!    on the same dot, dots at an implausible distance (more than 25 % off the nominal scale),
//!    or a second dot not to the right (more than 45 degrees off).
//! 2. Offset = the centre dot; rotation = the direction of the right dot, counter-clockwise as
//!    displayed, `atan2(-dv, du)` (image v points down); scale = spacing / distance [um/px].
//! 3. With `calibration.use_all_dots`, the other dots are looked for where step 2 puts them
//!    and every dot found enters a linear least-squares fit of the similarity transform
//!    `u = u0 + a x - b y, v = v0 - b x - a y` (a = cos t / s, b = sin t / s): more dots,
//!    less noise.
//!
//! The result is saved as TOML (`calibration.file`, next to the config; the file I/O is
//! `config::calibration_file`'s) and reloaded at start; without a file the nominal scale
//! applies, centred.
//!
//! Pure apart from OpenCV calls; imports nothing from tokio, axum, serialport or wgpu.

use std::path::PathBuf;

use nalgebra::{Matrix4, Vector2, Vector4};
use serde::{Deserialize, Serialize};

use super::blob_finder::{Blob, BlobLimits};
use super::disc_fit::{fit_disc, DiscFit, DiscSeed};
use super::frame_mat::{check_frame, PixelRect};
use super::refined_tracker::RoiSearch;
use super::vision_config::{CalibrationConfig, TrackerConfig};
use super::VisionError;
use crate::frame::Frame;
use crate::geometry::PixelTransform;

/// A calibration: the transform and how it was measured.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct MarkerCalibration {
    pub transform: PixelTransform,
    /// Refined centre of the centre dot [px].
    pub centre_dot_px: [f64; 2],
    /// Refined centre of the dot to its right [px].
    pub right_dot_px: [f64; 2],
    /// Dots in the final fit (2 to 5).
    pub dots_used: usize,
    /// Root-mean-square distance of the dots from where the transform puts them [px]
    /// (0 with two dots).
    pub residual_rms_px: f64,
}

#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum CalibrationError {
    #[error("the {which} click at ({x_px:.1}, {y_px:.1}) px is not on a marker dot (none within calibration.click_tolerance_px = {tolerance_px} px)")]
    NoDot {
        which: &'static str,
        x_px: f64,
        y_px: f64,
        tolerance_px: f64,
    },
    #[error("the {which} click ({x_px}, {y_px}) px is not a point inside the {width} x {height} px frame")]
    BadClick {
        which: &'static str,
        x_px: f64,
        y_px: f64,
        width: u32,
        height: u32,
    },
    #[error("both clicks found the same dot (centres {distance_px:.2} px apart): click the centre dot, then the dot to its right")]
    SameDot { distance_px: f64 },
    #[error("the dots are {measured_px:.1} px apart, but about {expected_px:.1} px is expected from calibration.dot_spacing_um and the nominal scale: is the second click on the neighbouring dot?")]
    Spacing { measured_px: f64, expected_px: f64 },
    #[error("the second dot lies {angle_deg:.1} degrees from the right of the centre dot: click the dot to the right")]
    NotToTheRight { angle_deg: f64 },
    #[error(transparent)]
    Vision(#[from] VisionError),
    #[error("calibration file {path}: {message}")]
    File { path: PathBuf, message: String },
}

/// Where the transform in use came from.
#[derive(Clone, Debug, PartialEq)]
pub enum TransformSource {
    /// The calibration file.
    Calibrated(PathBuf),
    /// No file yet: the nominal scale, rig origin at the image centre, no rotation.
    Nominal,
}

/// Calibrate from a frame of the marker plate and the two clicks [px].
pub fn calibrate(
    frame: &Frame,
    centre_click_px: Vector2<f64>,
    right_click_px: Vector2<f64>,
    config: &CalibrationConfig,
    tracker: &TrackerConfig,
    nominal_um_per_px: f64,
) -> Result<MarkerCalibration, CalibrationError> {
    check_frame(frame)?;
    let nominal = if nominal_um_per_px.is_finite() && nominal_um_per_px > 0.0 {
        nominal_um_per_px
    } else {
        1.0
    };
    let mut finder = DotFinder::new(config, tracker, nominal);
    let centre = finder.refine(frame, centre_click_px, "centre")?;
    let right = finder.refine(frame, right_click_px, "right")?;
    let d = right.centre_px - centre.centre_px;
    let distance_px = d.norm();
    if distance_px < centre.radius_px.max(right.radius_px) {
        return Err(CalibrationError::SameDot { distance_px });
    }
    let expected_px = config.dot_spacing_um / nominal;
    if (distance_px / expected_px - 1.0).abs() > 0.25 {
        return Err(CalibrationError::Spacing {
            measured_px: distance_px,
            expected_px,
        });
    }
    let rotation_rad = (-d.y).atan2(d.x);
    if rotation_rad.abs() > std::f64::consts::FRAC_PI_4 {
        return Err(CalibrationError::NotToTheRight {
            angle_deg: rotation_rad.to_degrees(),
        });
    }
    let two_dot = PixelTransform {
        origin_px: [centre.centre_px.x, centre.centre_px.y],
        rotation_rad,
        um_per_px: config.dot_spacing_um / distance_px,
    };
    let s = config.dot_spacing_um;
    let mut pairs = vec![
        (Vector2::new(0.0, 0.0), centre.centre_px),
        (Vector2::new(s, 0.0), right.centre_px),
    ];
    if config.use_all_dots {
        for rig in [
            Vector2::new(-s, 0.0),
            Vector2::new(0.0, s),
            Vector2::new(0.0, -s),
        ] {
            let predicted = two_dot.rig_to_px(rig);
            if let Ok(dot) = finder.refine(frame, predicted, "other") {
                pairs.push((rig, dot.centre_px));
            }
        }
    }
    let transform = if pairs.len() > 2 {
        fit_similarity(&pairs).unwrap_or(two_dot)
    } else {
        two_dot
    };
    let residual_rms_px = (pairs
        .iter()
        .map(|(rig, px)| (transform.rig_to_px(*rig) - px).norm_squared())
        .sum::<f64>()
        / pairs.len() as f64)
        .sqrt();
    Ok(MarkerCalibration {
        transform,
        centre_dot_px: [centre.centre_px.x, centre.centre_px.y],
        right_dot_px: [right.centre_px.x, right.centre_px.y],
        dots_used: pairs.len(),
        residual_rms_px,
    })
}

/// Least squares similarity transform (rotation, scale, offset; image v down) through
/// (rig [um], pixel [px]) pairs.
fn fit_similarity(pairs: &[(Vector2<f64>, Vector2<f64>)]) -> Option<PixelTransform> {
    let mut m = Matrix4::<f64>::zeros();
    let mut rhs = Vector4::<f64>::zeros();
    for (rig, px) in pairs {
        let ru = Vector4::new(1.0, 0.0, rig.x, -rig.y);
        let rv = Vector4::new(0.0, 1.0, -rig.y, -rig.x);
        m += ru * ru.transpose() + rv * rv.transpose();
        rhs += ru * px.x + rv * px.y;
    }
    let sol = m.cholesky()?.solve(&rhs);
    let (a, b) = (sol[2], sol[3]);
    let k = (a * a + b * b).sqrt();
    (k > 0.0 && sol.iter().all(|v| v.is_finite())).then(|| PixelTransform {
        origin_px: [sol[0], sol[1]],
        rotation_rad: b.atan2(a),
        um_per_px: 1.0 / k,
    })
}

/// Finds a marker dot near a click.
struct DotFinder {
    search: RoiSearch,
    blobs: Vec<Blob>,
    limits: BlobLimits,
    depth_fraction: f64,
    tolerance_px: f64,
    half_px: u32,
}

impl DotFinder {
    fn new(config: &CalibrationConfig, tracker: &TrackerConfig, nominal_um_per_px: f64) -> Self {
        let r = 0.5 * config.dot_diameter_um / nominal_um_per_px;
        DotFinder {
            search: RoiSearch::default(),
            blobs: Vec::new(),
            limits: BlobLimits {
                min_radius_px: 0.6 * r,
                max_radius_px: 1.5 * r,
            },
            depth_fraction: tracker.threshold_depth_fraction,
            tolerance_px: config.click_tolerance_px,
            half_px: (config.click_tolerance_px + 2.0 * r + 8.0).ceil() as u32,
        }
    }

    fn refine(
        &mut self,
        frame: &Frame,
        click: Vector2<f64>,
        which: &'static str,
    ) -> Result<DiscFit, CalibrationError> {
        let inside = click.x.is_finite()
            && click.y.is_finite()
            && (0.0..=frame.width as f64).contains(&click.x)
            && (0.0..=frame.height as f64).contains(&click.y);
        if !inside {
            return Err(CalibrationError::BadClick {
                which,
                x_px: click.x,
                y_px: click.y,
                width: frame.width,
                height: frame.height,
            });
        }
        let no_dot = CalibrationError::NoDot {
            which,
            x_px: click.x,
            y_px: click.y,
            tolerance_px: self.tolerance_px,
        };
        let rect = PixelRect::around(click.x, click.y, self.half_px, frame.width, frame.height)
            .ok_or(no_dot.clone())?;
        self.blobs.clear();
        if !self.search.blobs(
            frame,
            rect,
            self.depth_fraction,
            &self.limits,
            &mut self.blobs,
        )? {
            return Err(no_dot);
        }
        let (index, blob) = self
            .blobs
            .iter()
            .enumerate()
            .min_by(|a, b| {
                (a.1.centre_px - click)
                    .norm()
                    .total_cmp(&(b.1.centre_px - click).norm())
            })
            .map(|(i, b)| (i, *b))
            .ok_or(no_dot.clone())?;
        let others: Vec<DiscSeed> = self
            .blobs
            .iter()
            .enumerate()
            .filter(|&(i, _)| i != index)
            .map(|(_, b)| DiscSeed {
                centre_px: b.centre_px,
                radius_px: b.radius_px,
            })
            .collect();
        let seed = DiscSeed {
            centre_px: blob.centre_px,
            radius_px: blob.radius_px,
        };
        let fit = fit_disc(frame, &seed, &others).map_err(|_| no_dot.clone())?;
        if (fit.centre_px - click).norm() > self.tolerance_px {
            return Err(no_dot);
        }
        Ok(fit)
    }
}

/// The calibration as the text of its TOML file, with a readable header.
pub fn to_toml_text(calibration: &MarkerCalibration) -> Result<String, String> {
    let body = toml::to_string(calibration).map_err(|e| e.to_string())?;
    let t = &calibration.transform;
    Ok(format!(
        "# Camera calibration from the marker plate, written by microsteer.\n\
         # Rig origin at ({:.3}, {:.3}) px, rotation {:.4} deg (counter-clockwise as displayed),\n\
         # scale {:.6} um/px. Pixel frame: origin at the top-left corner of the top-left pixel.\n{body}",
        t.origin_px[0],
        t.origin_px[1],
        t.rotation_rad.to_degrees(),
        t.um_per_px
    ))
}

/// A calibration from the text of its TOML file, checked: a positive scale, finite numbers.
pub fn from_toml_text(text: &str) -> Result<MarkerCalibration, String> {
    let calibration: MarkerCalibration = toml::from_str(text).map_err(|e| e.to_string())?;
    let t = &calibration.transform;
    if !(t.um_per_px.is_finite() && t.um_per_px > 0.0) {
        return Err(format!("um_per_px must be positive, got {}", t.um_per_px));
    }
    if !(t.rotation_rad.is_finite() && t.origin_px.iter().all(|v| v.is_finite())) {
        return Err("origin_px and rotation_rad must be finite numbers".to_string());
    }
    Ok(calibration)
}
