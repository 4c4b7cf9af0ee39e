//! The vision settings: the tracker, the state estimator and the marker-plate calibration, with
//! units and defaults in the doc comments and `validate` beside them.

use serde::{Deserialize, Serialize};

use crate::params::{count_in, in_range, non_negative, positive, ParamError, ParamResult};

/// Which tracking algorithm follows the steered bead.
#[derive(Clone, Copy, Debug, Serialize, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum TrackerMode {
    /// Thesis Part I section II-D: ROI, mean-minus-std threshold, three erosions, moments,
    /// area gate.
    Thesis,
    /// Connected components, component choice, subpixel edge fit, error estimate, recovery.
    Refined,
}

impl std::str::FromStr for TrackerMode {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "thesis" => Ok(TrackerMode::Thesis),
            "refined" => Ok(TrackerMode::Refined),
            other => Err(format!(
                "unknown tracker mode `{other}`: use thesis or refined"
            )),
        }
    }
}

/// The particle tracker (`server/vision`). Sizes are in camera pixels unless the name says um.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct TrackerConfig {
    /// `"refined"` (default) or `"thesis"`.
    pub mode: TrackerMode,
    /// Half the side of the square region of interest around the predicted position [px].
    /// Default 48 (the ROI is 96 x 96 px, a 100 um bead is about 43 px across).
    pub roi_half_width_px: u32,
    /// Smallest diameter accepted as a bead [um]. Default 40.
    pub min_diameter_um: f64,
    /// Largest diameter accepted as a single bead [um]; larger dark blobs are split or refused.
    /// Default 140.
    pub max_diameter_um: f64,
    /// A pixel belongs to a dark object when it is darker than the local background by more
    /// than this fraction of the background (refined mode and full-frame detection). Default 0.25.
    pub threshold_depth_fraction: f64,
    /// Detections whose estimated standard error (per axis) exceeds this are reported as lost
    /// rather than used [px]. Default 0.3.
    pub max_error_px: f64,
    /// Largest accepted distance between the predicted and the detected position in one frame
    /// [px]; anything farther is refused, so the track never jumps. Default 30.
    pub max_jump_px: f64,
    /// Refined mode: after a loss, the full-frame search accepts a bead within
    /// `max_jump_px` x (1 + frames lost) of the last position, but never farther than this [px].
    /// Default 150.
    pub recovery_radius_px: f64,
    /// Thesis mode: iterations of the 3 x 3 erosion. Default 3 (thesis Part I II-D).
    pub thesis_erosions: u32,
    /// Thesis mode: the area gate accepts eroded areas within reference x (1 +- this). Default 0.5.
    pub thesis_area_tolerance: f64,
    /// Thesis mode: reference eroded area [px]; 0 calibrates it on the first detection (the
    /// clicked bead). The eroded area is much smaller than pi r^2. Default 0.
    pub thesis_reference_area_px: f64,
    /// All-particles tracking: largest distance between a track's predicted position and a
    /// detection it may be assigned to [px]. Default 25.
    pub assignment_gate_px: f64,
    /// All-particles tracking: a track not seen for more than this many frames is dropped.
    /// Default 5.
    pub max_missed_frames: u32,
}

impl Default for TrackerConfig {
    fn default() -> Self {
        TrackerConfig {
            mode: TrackerMode::Refined,
            roi_half_width_px: 48,
            min_diameter_um: 40.0,
            max_diameter_um: 140.0,
            threshold_depth_fraction: 0.25,
            max_error_px: 0.3,
            max_jump_px: 30.0,
            recovery_radius_px: 150.0,
            thesis_erosions: 3,
            thesis_area_tolerance: 0.5,
            thesis_reference_area_px: 0.0,
            assignment_gate_px: 25.0,
            max_missed_frames: 5,
        }
    }
}

/// State estimation: the Kalman filter and the thesis's Luenberger observer (`server/vision`).
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct EstimatorConfig {
    /// Expected fluid drift velocity, stationary standard deviation per axis [um/s]. Default 15
    /// (PHYSICS.md, "Disturbances").
    pub drift_sigma_um_s: f64,
    /// Correlation time of that drift [s]. Default 3.
    pub drift_correlation_s: f64,
    /// Relative uncertainty of the force model (alpha, field map), as a fraction of the
    /// force-driven velocity. Default 0.2.
    pub force_uncertainty: f64,
    /// Measurements farther than this many standard deviations from the prediction are refused
    /// as outliers. Default 6.
    pub outlier_gate_sigma: f64,
    /// Luenberger observer: the two closed-loop poles in the z-plane (each in [0, 1)).
    /// Default [0.0, 0.5]: the velocity pole at the bead's own (practically 0: it follows the force
    /// within a tick), the position pole at 0.5. Slower velocity poles need gains of order
    /// 1 / (velocity time constant) and amplify the position noise a thousandfold.
    pub observer_poles: [f64; 2],
    /// Time from a frame's exposure to when the command computed from it acts on the bead [s]:
    /// camera readout, processing, the serial link, the amplifiers. The Kalman filter predicts
    /// with the force acting over each part of a frame interval, and the controller steers the
    /// state predicted for when its command acts ([`super::ForceSchedule`]). Default 0 (acts at
    /// once: the twin without `sim.timing`); measure it on a rig with a step of current.
    pub actuation_delay_s: f64,
    /// The camera's exposure time [s]. A bead moving during it images as a smear whose centre
    /// is where it was half an exposure before the frame's timestamp (which marks the
    /// exposure's end); the filter measures that, not the position at the timestamp. Default 0
    /// (an instantaneous exposure, as the twin without `sim.timing.exposure_s`).
    pub exposure_s: f64,
    /// The drift estimate's bandwidth is at most this over the delay its loop closes through,
    /// `actuation_delay_s` plus half the frame interval (`crate::control::rate_schedule`: the
    /// hold subtracts the drift, so a faster drift closes a loop around the delay that a gain
    /// or timing error drives unstable). Default 0.25: a quarter of `1 / (2 pi delay)` [Hz];
    /// with the follower's `delay_gain_factor` 0.75, stable for force gains 0.6..1.4 and the
    /// delay told 0.7..1.3x at 10 to 100 Hz (`tests/rate_schedule.rs`). 0: no limit.
    pub drift_bandwidth_factor: f64,
}

impl Default for EstimatorConfig {
    fn default() -> Self {
        EstimatorConfig {
            drift_sigma_um_s: 15.0,
            drift_correlation_s: 3.0,
            force_uncertainty: 0.2,
            outlier_gate_sigma: 6.0,
            observer_poles: [0.0, 0.5],
            actuation_delay_s: 0.0,
            exposure_s: 0.0,
            drift_bandwidth_factor: 0.25,
        }
    }
}

/// Marker-plate calibration of the camera (thesis appendix "Markers").
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct CalibrationConfig {
    /// Where the calibration is persisted and reloaded at start (TOML, relative to the config
    /// file). Default "": `calibration.toml` in the data directory (`recording.data_dir`, else
    /// the XDG data home, `config::defaults`). Without the file the nominal scale applies.
    pub file: String,
    /// Distance between the plate's centre dot and its neighbours [um]. Default 300.
    pub dot_spacing_um: f64,
    /// Diameter of the plate's dots [um]. Default 80.
    pub dot_diameter_um: f64,
    /// A click must land within this distance of a dot's centre [px]. Default 25.
    pub click_tolerance_px: f64,
    /// Also use the dots left of, above and below the centre when they are found (least squares
    /// over all found dots). Default true.
    pub use_all_dots: bool,
}

impl Default for CalibrationConfig {
    fn default() -> Self {
        CalibrationConfig {
            file: String::new(),
            dot_spacing_um: 300.0,
            dot_diameter_um: 80.0,
            click_tolerance_px: 25.0,
            use_all_dots: true,
        }
    }
}

/// The marker plate's dots (thesis appendix "Markers"): a positive spacing and diameter, and dots
/// that do not touch. `section` names the spacing's section in the message (`calibration` for
/// the plate the tracker expects, `sim.marker_plate` for the one the twin renders).
pub fn check_marker_dots(section: &str, spacing_um: f64, diameter_um: f64) -> ParamResult {
    positive("dot_spacing_um", spacing_um)?;
    positive("dot_diameter_um", diameter_um)?;
    if diameter_um >= spacing_um {
        return Err(ParamError::new(
            "dot_diameter_um",
            format!(
                "dots would touch: must be less than {section}.dot_spacing_um ({spacing_um}), got {diameter_um}"
            ),
        ));
    }
    Ok(())
}

impl TrackerConfig {
    pub fn validate(&self) -> ParamResult {
        count_in("roi_half_width_px", self.roi_half_width_px as usize, 8, 512)?;
        positive("min_diameter_um", self.min_diameter_um)?;
        positive("max_diameter_um", self.max_diameter_um)?;
        if self.max_diameter_um <= self.min_diameter_um {
            return Err(ParamError::new(
                "max_diameter_um",
                format!(
                    "must exceed tracker.min_diameter_um ({}), got {}",
                    self.min_diameter_um, self.max_diameter_um
                ),
            ));
        }
        in_range(
            "threshold_depth_fraction",
            self.threshold_depth_fraction,
            0.02,
            0.95,
        )?;
        positive("max_error_px", self.max_error_px)?;
        positive("max_jump_px", self.max_jump_px)?;
        positive("recovery_radius_px", self.recovery_radius_px)?;
        count_in("thesis_erosions", self.thesis_erosions as usize, 0, 20)?;
        in_range(
            "thesis_area_tolerance",
            self.thesis_area_tolerance,
            0.01,
            10.0,
        )?;
        non_negative("thesis_reference_area_px", self.thesis_reference_area_px)?;
        positive("assignment_gate_px", self.assignment_gate_px)?;
        count_in(
            "max_missed_frames",
            self.max_missed_frames as usize,
            0,
            10_000,
        )
    }
}

impl EstimatorConfig {
    pub fn validate(&self) -> ParamResult {
        non_negative("drift_sigma_um_s", self.drift_sigma_um_s)?;
        positive("drift_correlation_s", self.drift_correlation_s)?;
        non_negative("force_uncertainty", self.force_uncertainty)?;
        positive("outlier_gate_sigma", self.outlier_gate_sigma)?;
        in_range(
            "drift_bandwidth_factor",
            self.drift_bandwidth_factor,
            0.0,
            10.0,
        )?;
        for (name, value) in [
            ("actuation_delay_s", self.actuation_delay_s),
            ("exposure_s", self.exposure_s),
        ] {
            if !(value.is_finite() && (0.0..1.0).contains(&value)) {
                return Err(ParamError::new(
                    name,
                    format!("must lie in [0, 1) s, got {value}"),
                ));
            }
        }
        for pole in self.observer_poles {
            if !(pole.is_finite() && (0.0..1.0).contains(&pole)) {
                return Err(ParamError::new(
                    "observer_poles",
                    format!("each pole must lie in [0, 1) (inside the unit circle), got {pole}"),
                ));
            }
        }
        Ok(())
    }
}

impl CalibrationConfig {
    pub fn validate(&self) -> ParamResult {
        check_marker_dots("calibration", self.dot_spacing_um, self.dot_diameter_um)?;
        positive("click_tolerance_px", self.click_tolerance_px)
    }
}
