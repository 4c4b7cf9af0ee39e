//! Vision: finding beads in camera frames, following them, estimating their state, and
//! calibrating the camera against the marker plate.
//!
//! | module | owns |
//! | --- | --- |
//! | [`tracker`] | [`Tracker`]: one bead, every tick, in thesis or refined mode |
//! | [`thesis_tracker`] | the tracker of thesis Part I section II-D, faithfully |
//! | [`refined_tracker`] | components in the ROI, component choice, subpixel fit, recovery |
//! | [`particle_detector`] | full-frame detection of every bead |
//! | [`multi_tracker`] | stable track ids for every bead (gated optimal assignment) |
//! | [`assignment`] | the minimum-cost assignment (Hungarian method) with a gate |
//! | [`blob_finder`] | dark blobs from a mask: holes filled, touching beads split |
//! | [`background`] | the local background a dark object is measured against |
//! | [`disc_fit`] | the subpixel disc-edge fit and its error estimate |
//! | [`kalman_estimator`] | position and velocity with covariance, driven by the known force |
//! | [`force_schedule`] | which commanded force acts when, with the actuation delay |
//! | [`innovation_monitor`] | the NIS consistency test: does the filter's model still fit? |
//! | [`luenberger_observer`] | the thesis's observer (Part II II-D), matrices from physics |
//! | [`moving_average_velocity`] | the thesis's baseline: differentiate a moving average |
//! | [`marker_calibration`] | the camera-to-rig transform from the marker plate, persisted |
//!
//! **Pixel convention**, everywhere: the origin is the top-left corner of the top-left pixel,
//! u right, v down, so the centre of pixel (0, 0) is (0.5, 0.5) (as in [`crate::geometry`]).
//! OpenCV reports positions in pixel indices (centre of pixel (0, 0) at (0, 0)); every place
//! that reads an OpenCV position adds 0.5 and says so.
//!
//! Pure apart from OpenCV calls: imports nothing from tokio, axum, serialport or wgpu. Nothing
//! here panics on any frame: malformed frames and OpenCV failures come back as
//! [`VisionError`], and a bead that cannot be found as [`TrackLost`].

pub mod assignment;
pub mod background;
pub mod blob_finder;
pub mod disc_fit;
pub mod force_schedule;
mod frame_mat;
pub mod innovation_monitor;
pub mod kalman_estimator;
pub mod luenberger_observer;
pub mod marker_calibration;
pub mod moving_average_velocity;
pub mod multi_tracker;
pub mod particle_detector;
pub mod refined_tracker;
pub mod thesis_tracker;
pub mod tracker;
pub mod vision_config;

use nalgebra::Vector2;

pub use force_schedule::ForceSchedule;
pub use innovation_monitor::{InnovationMonitor, MonitorSettings, MonitorState, Verdict};
pub use kalman_estimator::{EstimatorError, KalmanEstimator, StateEstimate};
pub use luenberger_observer::LuenbergerObserver;
pub use marker_calibration::{CalibrationError, MarkerCalibration};
pub use moving_average_velocity::MovingAverageVelocity;
pub use multi_tracker::{MultiTracker, Track};
pub use particle_detector::ParticleDetector;
pub use tracker::{TrackLost, Tracker};
pub use vision_config::{CalibrationConfig, EstimatorConfig, TrackerConfig, TrackerMode};

use crate::geometry::PixelTransform;

/// One bead found in one frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Detection {
    /// Centre, pixel frame [px] (centre of pixel (0, 0) is (0.5, 0.5)).
    pub x_px: f64,
    pub y_px: f64,
    /// Area of the bead's blob [px]: refined mode the thresholded blob with its holes filled
    /// (about pi r^2), thesis mode the eroded area from the image moments (much smaller).
    pub area_px: f64,
    /// Estimated standard error of each coordinate [px]: refined mode from the fit's covariance
    /// (residual noise x (J^T J)^-1), thesis mode a binary-edge estimate.
    pub err_px: f64,
    /// Radius of the bead's edge [px] (refined: fitted; thesis: sqrt(area / pi)).
    pub radius_px: f64,
    /// The frame's sequence number and timestamp [s].
    pub seq: u64,
    pub timestamp_s: f64,
}

impl Detection {
    pub fn position_px(&self) -> Vector2<f64> {
        Vector2::new(self.x_px, self.y_px)
    }

    /// Centre in the rig frame [um] through the camera calibration.
    pub fn position_um(&self, transform: &PixelTransform) -> Vector2<f64> {
        transform.px_to_rig(self.position_px())
    }

    /// Standard error of each rig coordinate [um].
    pub fn sigma_um(&self, transform: &PixelTransform) -> f64 {
        self.err_px * transform.um_per_px
    }
}

/// Why a frame could not be processed at all.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum VisionError {
    #[error("malformed frame: {width} x {height} px but {len} bytes of data")]
    BadFrame { width: u32, height: u32, len: usize },
    #[error("frame of {width} x {height} px is too small (needs at least {min_px} px each way)")]
    FrameTooSmall {
        width: u32,
        height: u32,
        min_px: u32,
    },
    #[error("OpenCV failed in {step}: {message}")]
    OpenCv { step: &'static str, message: String },
}
