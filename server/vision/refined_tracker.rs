//! The refined tracker: the thesis's ROI tracker (Part I II-D) improved where the thesis says
//! it is weak.
//!
//! Per frame, in a ROI around the predicted (or last) position:
//! 1. The ROI at half resolution (2 x 2 means), smoothed by a 3 x 3 Gaussian, for the mask only
//!    (`RoiSearch`); the measurement later uses the original frame at full resolution.
//! 2. The ROI's background plane from its border ([`super::background::border_plane`]) and the
//!    dark mask relative to it: illumination gradients do not move the threshold.
//! 3. Blobs: connected components, holes filled (ring-shaped beads with a bright lensing
//!    centre become discs), touching beads split ([`super::blob_finder`]). A second particle or
//!    debris in the ROI is its own blob and no longer corrupts the centroid.
//! 4. The blob is chosen by predicted position, area (against the last detection) and
//!    circularity: cost `(d / max_jump)^2 + (ln(A / A_last) / ln 1.5)^2 + ((1 - circ) / 0.15)^2`,
//!    blobs farther than `tracker.max_jump_px` are never chosen. A chosen blob cut by the ROI's
//!    edge is looked at again in a ROI centred on it.
//! 5. Subpixel position from the disc-edge fit on the original frame, the other blobs left out
//!    ([`super::disc_fit`]), with its error estimate. A fit that moves beyond `max_jump_px`, or
//!    whose error exceeds `tracker.max_error_px`, is not used: the bead is reported lost rather
//!    than the track jumping.
//! 6. When the ROI holds no usable blob (the bead may have left it), a full-frame search
//!    ([`super::particle_detector`]) recovers the bead: the detection nearest the last position
//!    within `max_jump_px x (1 + frames lost)` (at most `tracker.recovery_radius_px`), with the
//!    lost bead's radius within 15 %, and unambiguous (no second such detection within twice
//!    its distance). When the bead's blob is in the ROI but cannot be measured (failed fit,
//!    too uncertain) there is no search: it would only risk adopting a neighbour.
//!
//! Pure apart from OpenCV calls; imports nothing from tokio, axum, serialport or wgpu.

use nalgebra::Vector2;
use opencv::core::{Mat, Size, BORDER_REPLICATE};
use opencv::imgproc;
use opencv::prelude::*;

use super::background::{border_plane, roi_dark_mask};
use super::blob_finder::{Blob, BlobFinder, BlobLimits, MaskPlacement};
use super::disc_fit::{fit_disc_from, DiscFit, DiscSeed};
use super::frame_mat::{check_frame, cv, frame_mat, mat_bytes, PixelRect};
use super::particle_detector::{DetectorParams, ParticleDetector};
use super::tracker::TrackLost;
use super::vision_config::TrackerConfig;
use super::{Detection, VisionError};
use crate::frame::Frame;

pub struct RefinedTracker {
    params: DetectorParams,
    roi_half_width_px: u32,
    max_jump_px: f64,
    recovery_radius_px: f64,
    detector: ParticleDetector,
    search: RoiSearch,
    blobs: Vec<Blob>,
    start: Option<Vector2<f64>>,
    last: Option<Detection>,
    /// The last fit: its edge shape starts the next one.
    last_fit: Option<DiscFit>,
    frames_lost: u32,
}

impl RefinedTracker {
    pub fn new(config: &TrackerConfig, um_per_px: f64) -> Self {
        let params = DetectorParams::from_config(config, um_per_px);
        RefinedTracker {
            params,
            roi_half_width_px: config.roi_half_width_px,
            max_jump_px: config.max_jump_px,
            recovery_radius_px: config.recovery_radius_px,
            detector: ParticleDetector::new(params),
            search: RoiSearch::default(),
            blobs: Vec::new(),
            start: None,
            last: None,
            last_fit: None,
            frames_lost: 0,
        }
    }

    pub fn start_at(&mut self, p_px: Vector2<f64>) {
        self.start = Some(p_px);
        self.last = None;
        self.last_fit = None;
        self.frames_lost = 0;
    }

    pub fn last(&self) -> Option<&Detection> {
        self.last.as_ref()
    }

    /// Frames since the last detection.
    pub fn frames_lost(&self) -> u32 {
        self.frames_lost
    }

    pub fn update(
        &mut self,
        frame: &Frame,
        prediction_px: Option<Vector2<f64>>,
    ) -> Result<Detection, TrackLost> {
        check_frame(frame)?;
        let centre = prediction_px
            .filter(|p| p.x.is_finite() && p.y.is_finite())
            .or(self.last.map(|d| d.position_px()))
            .or(self.start)
            .ok_or(TrackLost::NoStart)?;
        let result = match self.in_roi(frame, centre, true) {
            Ok(d) => Ok(d),
            Err(TrackLost::Vision(e)) => Err(TrackLost::Vision(e)),
            // Nothing usable in the ROI: the bead may have moved out of it.
            Err(reason @ (TrackLost::NotFound { .. } | TrackLost::TooFar { .. })) => {
                self.frames_lost = self.frames_lost.saturating_add(1);
                self.recover(frame, centre).ok_or(reason)
            }
            // The bead is in view but cannot be measured this frame: a full-frame search
            // would only risk adopting a neighbour.
            Err(reason) => {
                self.frames_lost = self.frames_lost.saturating_add(1);
                Err(reason)
            }
        };
        if let Ok(d) = result {
            self.last = Some(d);
            self.frames_lost = 0;
        }
        result
    }

    /// Steps 1-5 in the ROI around `centre`.
    fn in_roi(
        &mut self,
        frame: &Frame,
        centre: Vector2<f64>,
        may_recentre: bool,
    ) -> Result<Detection, TrackLost> {
        self.in_roi_around(frame, centre, centre, may_recentre)
    }

    fn in_roi_around(
        &mut self,
        frame: &Frame,
        prediction: Vector2<f64>,
        roi_centre: Vector2<f64>,
        may_recentre: bool,
    ) -> Result<Detection, TrackLost> {
        let not_found = TrackLost::NotFound {
            x_px: prediction.x,
            y_px: prediction.y,
        };
        let rect = PixelRect::around(
            roi_centre.x,
            roi_centre.y,
            self.roi_half_width_px,
            frame.width,
            frame.height,
        )
        .ok_or(not_found.clone())?;
        self.blobs.clear();
        if !self.search.blobs(
            frame,
            rect,
            self.params.depth_fraction,
            &self.params.limits,
            &mut self.blobs,
        )? {
            return Err(not_found);
        }
        let reference_area = self.last.map(|d| d.area_px);
        let max_jump = self.max_jump_px;
        let cost = |b: &Blob| {
            let d = (b.centre_px - prediction).norm();
            let area = reference_area.map_or(0.0, |a| ((b.area_px / a).ln() / 1.5f64.ln()).powi(2));
            (d / max_jump).powi(2) + area + ((1.0 - b.circularity) / 0.15).powi(2)
        };
        let best = self
            .blobs
            .iter()
            .enumerate()
            .filter(|(_, b)| (b.centre_px - prediction).norm() <= max_jump + 0.5 * b.radius_px)
            .min_by(|a, b| cost(a.1).total_cmp(&cost(b.1)))
            .map(|(i, b)| (i, *b));
        let Some((index, blob)) = best else {
            return Err(
                match self
                    .blobs
                    .iter()
                    .map(|b| (b.centre_px - prediction).norm())
                    .reduce(f64::min)
                {
                    Some(distance_px) => TrackLost::TooFar {
                        distance_px,
                        max_px: max_jump,
                    },
                    None => not_found,
                },
            );
        };
        if blob.touches_edge && may_recentre && (blob.centre_px - roi_centre).norm() > 1.0 {
            return self.in_roi_around(frame, prediction, blob.centre_px, false);
        }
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
        let fit =
            fit_disc_from(frame, &seed, self.last_fit.as_ref(), &others).map_err(TrackLost::Fit)?;
        let moved_px = (fit.centre_px - blob.centre_px).norm();
        let max_moved_px = (0.5 * blob.radius_px).max(4.0);
        if moved_px > max_moved_px {
            return Err(TrackLost::FitMoved {
                moved_px,
                max_px: max_moved_px,
            });
        }
        let distance_px = (fit.centre_px - prediction).norm();
        if distance_px > max_jump {
            return Err(TrackLost::TooFar {
                distance_px,
                max_px: max_jump,
            });
        }
        let limits = self.params.limits;
        let area_px = blob.area_px;
        if fit.radius_px < 0.8 * limits.min_radius_px || fit.radius_px > 1.25 * limits.max_radius_px
        {
            let area = |r: f64| std::f64::consts::PI * r * r;
            return Err(TrackLost::AreaGate {
                area_px: area(fit.radius_px),
                min_px: area(0.8 * limits.min_radius_px),
                max_px: area(1.25 * limits.max_radius_px),
            });
        }
        if fit.err_px > self.params.max_error_px {
            return Err(TrackLost::Uncertain {
                err_px: fit.err_px,
                max_px: self.params.max_error_px,
            });
        }
        self.last_fit = Some(fit);
        Ok(Detection {
            x_px: fit.centre_px.x,
            y_px: fit.centre_px.y,
            area_px,
            err_px: fit.err_px,
            radius_px: fit.radius_px,
            seq: frame.seq,
            timestamp_s: frame.timestamp_s,
        })
    }

    /// Step 6: the full-frame search after a loss. A candidate must lie within the recovery
    /// radius, have the lost bead's radius within 15 %, and be unambiguous: no second such
    /// candidate within twice its distance.
    fn recover(&mut self, frame: &Frame, centre: Vector2<f64>) -> Option<Detection> {
        let anchor = self.last.map(|d| d.position_px()).unwrap_or(centre);
        let radius =
            (self.max_jump_px * (1.0 + self.frames_lost as f64)).min(self.recovery_radius_px);
        let last_radius = self.last.map(|d| d.radius_px);
        let detections = self.detector.detect(frame).ok()?;
        let mut candidates: Vec<(f64, Detection)> = detections
            .iter()
            .filter(|d| last_radius.is_none_or(|r| (d.radius_px / r - 1.0).abs() <= 0.15))
            .map(|d| ((d.position_px() - anchor).norm(), *d))
            .filter(|(distance, _)| *distance <= radius)
            .collect();
        candidates.sort_by(|a, b| a.0.total_cmp(&b.0));
        match candidates.as_slice() {
            [] => None,
            [(_, only)] => Some(*only),
            [(best, d), (second, _), ..] => (*second > 2.0 * best.max(1.0)).then_some(*d),
        }
    }
}

/// Steps 1-3 of the refined tracker in one ROI (also used by the marker calibration), with
/// its scratch space.
///
/// The blobs are found at half resolution, as the full-frame detector does: a bead is ~20 px
/// in radius at the default scale, 10 px at half, ample for its blob, its holes and a split
/// of touching beads; the blob is only the seed, the disc fit measures at full resolution.
/// Halving (2 x 2 means) and a 3 x 3 Gaussian smooth the mask's noise about as the 5 x 5
/// (sigma 1 px) did at full resolution, for a quarter of the pixels in every step.
#[derive(Default)]
pub(crate) struct RoiSearch {
    finder: BlobFinder,
    half: Mat,
    smoothed: Mat,
    smoothed_bytes: Vec<u8>,
    mask: Vec<u8>,
}

impl RoiSearch {
    /// Append the blobs in `rect` of `frame` to `out`; `false` when the ROI has no usable
    /// background (too small).
    pub(crate) fn blobs(
        &mut self,
        frame: &Frame,
        rect: PixelRect,
        depth_fraction: f64,
        limits: &BlobLimits,
        out: &mut Vec<Blob>,
    ) -> Result<bool, VisionError> {
        let (hw, hh) = ((rect.w / 2).max(1) as usize, (rect.h / 2).max(1) as usize);
        {
            let mat = frame_mat(frame)?;
            let roi = mat.roi(rect.cv_rect()).map_err(cv("ROI"))?;
            imgproc::resize(
                &roi,
                &mut self.half,
                Size::new(hw as i32, hh as i32),
                0.0,
                0.0,
                imgproc::INTER_AREA,
            )
            .map_err(cv("halving the ROI"))?;
            imgproc::gaussian_blur(
                &self.half,
                &mut self.smoothed,
                Size::new(3, 3),
                0.8,
                0.8,
                BORDER_REPLICATE,
            )
            .map_err(cv("smoothing the ROI"))?;
        }
        mat_bytes(&self.smoothed, &mut self.smoothed_bytes)?;
        let Some(plane) = border_plane(&frame.data, frame.width as usize, rect) else {
            return Ok(false);
        };
        let placement = MaskPlacement {
            scale: Vector2::new(rect.w as f64 / hw as f64, rect.h as f64 / hh as f64),
            offset_px: Vector2::new(rect.x0 as f64, rect.y0 as f64),
        };
        roi_dark_mask(
            &self.smoothed_bytes,
            (hw, hh),
            placement,
            &plane,
            depth_fraction,
            &mut self.mask,
        );
        self.finder
            .find(&self.mask, (hw, hh), placement, limits, out)?;
        Ok(true)
    }
}
