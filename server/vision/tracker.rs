//! [`Tracker`]: follows the steered bead, one frame per control tick.
//!
//! The loop calls [`Tracker::update`] with each frame and, when it has one, a predicted
//! position (the estimator's, converted to pixels); without a prediction the last known
//! position is used (as in the thesis). A tick either gives a [`Detection`] or says why the
//! bead was not found ([`TrackLost`]); the position is then not updated and the loop coasts on
//! its estimate. Nothing here panics or blocks on any frame.
//!
//! Two modes ([`TrackerMode`], config `tracker.mode`):
//! - **thesis** ([`super::thesis_tracker`]): faithful to thesis Part I section II-D;
//! - **refined** (the default, [`super::refined_tracker`]): components, subpixel fit, error
//!   estimate, full-frame recovery.
//!
//! Pure apart from OpenCV calls; imports nothing from tokio, axum, serialport or wgpu.

use nalgebra::Vector2;

use super::disc_fit::DiscFitError;
use super::particle_detector::{DetectorParams, ParticleDetector};
use super::refined_tracker::RefinedTracker;
use super::thesis_tracker::ThesisTracker;
use super::vision_config::{TrackerConfig, TrackerMode};
use super::{Detection, VisionError};
use crate::frame::Frame;

/// Why no detection came out of a frame. The track keeps its last position.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum TrackLost {
    #[error("no start position: click the bead or give a predicted position")]
    NoStart,
    #[error("no bead in the ROI around ({x_px:.1}, {y_px:.1}) px")]
    NotFound { x_px: f64, y_px: f64 },
    #[error("area {area_px:.0} px is outside the gate [{min_px:.0}, {max_px:.0}] px")]
    AreaGate {
        area_px: f64,
        min_px: f64,
        max_px: f64,
    },
    #[error("the nearest bead is {distance_px:.1} px from the prediction, beyond tracker.max_jump_px = {max_px}")]
    TooFar { distance_px: f64, max_px: f64 },
    #[error("the subpixel fit moved {moved_px:.1} px from its blob (at most {max_px:.1}): not this bead's edge")]
    FitMoved { moved_px: f64, max_px: f64 },
    #[error("estimated error {err_px:.3} px exceeds tracker.max_error_px = {max_px}")]
    Uncertain { err_px: f64, max_px: f64 },
    #[error("the subpixel fit failed: {0}")]
    Fit(DiscFitError),
    #[error(transparent)]
    Vision(#[from] VisionError),
}

enum Inner {
    Thesis(ThesisTracker),
    Refined(Box<RefinedTracker>),
}

/// The single-bead tracker the control loop calls every tick.
pub struct Tracker {
    inner: Inner,
    config: TrackerConfig,
    um_per_px: f64,
}

impl Tracker {
    /// A tracker in `config.mode` for a camera of `um_per_px` (the calibration's scale).
    pub fn new(config: &TrackerConfig, um_per_px: f64) -> Self {
        Self::with_mode(config, um_per_px, config.mode)
    }

    pub fn with_mode(config: &TrackerConfig, um_per_px: f64, mode: TrackerMode) -> Self {
        let inner = match mode {
            TrackerMode::Thesis => Inner::Thesis(ThesisTracker::new(config)),
            TrackerMode::Refined => {
                Inner::Refined(Box::new(RefinedTracker::new(config, um_per_px)))
            }
        };
        Tracker {
            inner,
            config: config.clone(),
            um_per_px,
        }
    }

    pub fn mode(&self) -> TrackerMode {
        match self.inner {
            Inner::Thesis(_) => TrackerMode::Thesis,
            Inner::Refined(_) => TrackerMode::Refined,
        }
    }

    /// Start (or restart) at a clicked point [px].
    pub fn start_at(&mut self, x_px: f64, y_px: f64) {
        let p = Vector2::new(x_px, y_px);
        match &mut self.inner {
            Inner::Thesis(t) => t.start_at(p),
            Inner::Refined(t) => t.start_at(p),
        }
    }

    /// Find the bead in `frame`, near `prediction_px` if given, else near the last position.
    pub fn update(
        &mut self,
        frame: &Frame,
        prediction_px: Option<Vector2<f64>>,
    ) -> Result<Detection, TrackLost> {
        match &mut self.inner {
            Inner::Thesis(t) => t.update(frame, prediction_px),
            Inner::Refined(t) => t.update(frame, prediction_px),
        }
    }

    /// Start on the bead nearest `near_px` (default: the frame centre) found by a full-frame
    /// detection, and return it.
    pub fn acquire(
        &mut self,
        frame: &Frame,
        near_px: Option<Vector2<f64>>,
    ) -> Result<Detection, TrackLost> {
        let mut detector =
            ParticleDetector::new(DetectorParams::from_config(&self.config, self.um_per_px));
        let near = near_px.unwrap_or(Vector2::new(
            frame.width as f64 * 0.5,
            frame.height as f64 * 0.5,
        ));
        let best = detector
            .detect(frame)?
            .iter()
            .min_by(|a, b| {
                (a.position_px() - near)
                    .norm()
                    .total_cmp(&(b.position_px() - near).norm())
            })
            .copied()
            .ok_or(TrackLost::NotFound {
                x_px: near.x,
                y_px: near.y,
            })?;
        self.start_at(best.x_px, best.y_px);
        // The thesis tracker measures its reference area on its own first detection.
        self.update(frame, None)
    }

    /// The last detection, if the bead has been found.
    pub fn last(&self) -> Option<&Detection> {
        match &self.inner {
            Inner::Thesis(t) => t.last(),
            Inner::Refined(t) => t.last(),
        }
    }
}
