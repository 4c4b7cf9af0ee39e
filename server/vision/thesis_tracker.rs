//! The tracker of thesis Part I section II-D (Fig. 6), faithfully:
//!
//! 1. A region of interest around the last known position of the particle (or a clicked
//!    point).
//! 2. Adaptive threshold: pixels at or below mean - standard deviation of the ROI's grey levels
//!    are the (dark) particle.
//! 3. Three iterations of an erosion filter (3 x 3) to remove noise.
//! 4. Image moments of the eroded binary image: centroid m10/m00, m01/m00 and area m00.
//! 5. Area gate: if the area is too small or too large to be a particle, nothing was detected
//!    and the coordinates are not updated. The gate is calibrated on the *eroded* area, which
//!    is much smaller than pi r^2 (about pi (r - 3)^2 for a solid disc, less for a ring): by
//!    default the eroded area at the first detection (the clicked bead) is the reference and
//!    the gate is reference x (1 +- `tracker.thesis_area_tolerance`).
//!
//! Everything in the ROI enters the moments, so a second particle in the ROI corrupts the
//! centroid: the limitation the thesis states, kept here on purpose.
//!
//! The thesis gives no error estimate; [`Detection::err_px`] is a binary-edge estimate: each
//! of the ~2 pi R edge pixels of the blob flips with the noise with a variance of at most 1/4,
//! giving a centroid standard error of about `0.5 / sqrt(pi R)` per axis.
//!
//! Pure apart from OpenCV calls; imports nothing from tokio, axum, serialport or wgpu.

use nalgebra::Vector2;
use opencv::core::{Mat, Point, BORDER_CONSTANT};
use opencv::imgproc;
use opencv::prelude::*;

use super::frame_mat::{check_frame, cv, frame_mat, PixelRect};
use super::tracker::TrackLost;
use super::vision_config::TrackerConfig;
use super::Detection;
use crate::frame::Frame;

pub struct ThesisTracker {
    roi_half_width_px: u32,
    erosions: i32,
    tolerance: f64,
    reference_area_px: f64,
    /// `tracker.thesis_reference_area_px`: 0 = measured anew at every click.
    configured_reference_px: f64,
    start: Option<Vector2<f64>>,
    last: Option<Detection>,
    binary: Mat,
    eroded: Mat,
}

impl ThesisTracker {
    pub fn new(config: &TrackerConfig) -> Self {
        ThesisTracker {
            roi_half_width_px: config.roi_half_width_px,
            erosions: config.thesis_erosions as i32,
            tolerance: config.thesis_area_tolerance,
            reference_area_px: config.thesis_reference_area_px,
            configured_reference_px: config.thesis_reference_area_px,
            start: None,
            last: None,
            binary: Mat::default(),
            eroded: Mat::default(),
        }
    }

    /// The ROI centre for the next frame is the clicked point; the clicked bead's own area
    /// becomes the reference (unless one is configured), not the last bead's.
    pub fn start_at(&mut self, p_px: Vector2<f64>) {
        self.start = Some(p_px);
        self.last = None;
        self.reference_area_px = self.configured_reference_px;
    }

    pub fn last(&self) -> Option<&Detection> {
        self.last.as_ref()
    }

    /// The reference eroded area of the gate [px] (0 until calibrated).
    pub fn reference_area_px(&self) -> f64 {
        self.reference_area_px
    }

    pub fn update(
        &mut self,
        frame: &Frame,
        prediction_px: Option<Vector2<f64>>,
    ) -> Result<Detection, TrackLost> {
        check_frame(frame)?;
        let centre = prediction_px
            .or(self.last.map(|d| d.position_px()))
            .or(self.start)
            .ok_or(TrackLost::NoStart)?;
        let not_found = TrackLost::NotFound {
            x_px: centre.x,
            y_px: centre.y,
        };
        let rect = PixelRect::around(
            centre.x,
            centre.y,
            self.roi_half_width_px,
            frame.width,
            frame.height,
        )
        .ok_or(not_found.clone())?;
        let mat = frame_mat(frame)?;
        let roi = mat.roi(rect.cv_rect()).map_err(cv("thesis ROI"))?;
        // Step 2: threshold at mean - std; dark pixels become 255.
        let mut mean = Mat::default();
        let mut std = Mat::default();
        opencv::core::mean_std_dev(&roi, &mut mean, &mut std, &opencv::core::no_array())
            .map_err(cv("ROI mean and standard deviation"))?;
        let mean = *mean.at_2d::<f64>(0, 0).map_err(cv("ROI mean"))?;
        let std = *std
            .at_2d::<f64>(0, 0)
            .map_err(cv("ROI standard deviation"))?;
        imgproc::threshold(
            &roi,
            &mut self.binary,
            mean - std,
            255.0,
            imgproc::THRESH_BINARY_INV,
        )
        .map_err(cv("thesis threshold"))?;
        // Step 3: three 3 x 3 erosions (OpenCV's default kernel); outside the ROI counts as set.
        let border = imgproc::morphology_default_border_value().map_err(cv("border value"))?;
        imgproc::erode(
            &self.binary,
            &mut self.eroded,
            &Mat::default(),
            Point::new(-1, -1),
            self.erosions,
            BORDER_CONSTANT,
            border,
        )
        .map_err(cv("thesis erosion"))?;
        // Step 4: moments of the binary image.
        let m = imgproc::moments(&self.eroded, true).map_err(cv("thesis moments"))?;
        let area = m.m00;
        if area.is_nan() || area <= 0.0 {
            return Err(not_found);
        }
        // OpenCV's moments count pixel (0, 0) at (0, 0); our pixel centres are at +0.5.
        let x = rect.x0 as f64 + m.m10 / area + 0.5;
        let y = rect.y0 as f64 + m.m01 / area + 0.5;
        // Step 5: the area gate, calibrated on the first detection.
        if self.reference_area_px <= 0.0 {
            self.reference_area_px = area;
        }
        let (min_px, max_px) = (
            self.reference_area_px * (1.0 - self.tolerance).max(0.0),
            self.reference_area_px * (1.0 + self.tolerance),
        );
        if area < min_px || area > max_px {
            return Err(TrackLost::AreaGate {
                area_px: area,
                min_px,
                max_px,
            });
        }
        let radius_px = (area / std::f64::consts::PI).sqrt();
        let detection = Detection {
            x_px: x,
            y_px: y,
            area_px: area,
            err_px: 0.5 / (std::f64::consts::PI * radius_px.max(0.5)).sqrt(),
            radius_px,
            seq: frame.seq,
            timestamp_s: frame.timestamp_s,
        };
        self.last = Some(detection);
        Ok(detection)
    }
}
