//! Full-frame detection of every bead.
//!
//! 1. Background and dark mask at half resolution ([`super::background::FrameBackground`]):
//!    illumination gradients and vignetting do not move the threshold.
//! 2. Blobs: components, holes filled, touching beads split ([`super::blob_finder`]).
//! 3. Each blob refined on the original full-resolution frame by the disc-edge fit
//!    ([`super::disc_fit`]), leaving out its neighbours' pixels; beads that touch or nearly
//!    touch are fitted a second time with their neighbours' fitted discs left out.
//! 4. Refused: fits that fail, move far from their blob, have a radius outside the limits or an
//!    error estimate above `tracker.max_error_px`; two fits of one bead keep the better one.
//!
//! Pure apart from OpenCV calls; imports nothing from tokio, axum, serialport or wgpu.

use nalgebra::Vector2;

use super::background::FrameBackground;
use super::blob_finder::{Blob, BlobFinder, BlobLimits, MaskPlacement};
use super::disc_fit::{fit_disc, DiscFit, DiscSeed};
use super::vision_config::TrackerConfig;
use super::{Detection, VisionError};
use crate::frame::Frame;

/// What the detector accepts, in camera pixels.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DetectorParams {
    pub limits: BlobLimits,
    /// See `tracker.threshold_depth_fraction`.
    pub depth_fraction: f64,
    /// See `tracker.max_error_px`.
    pub max_error_px: f64,
}

impl DetectorParams {
    /// From the tracker config at the camera's scale [um/px].
    pub fn from_config(config: &TrackerConfig, um_per_px: f64) -> Self {
        let scale = if um_per_px.is_finite() && um_per_px > 0.0 {
            um_per_px
        } else {
            1.0
        };
        DetectorParams {
            limits: BlobLimits {
                min_radius_px: 0.5 * config.min_diameter_um / scale,
                max_radius_px: 0.5 * config.max_diameter_um / scale,
            },
            depth_fraction: config.threshold_depth_fraction,
            max_error_px: config.max_error_px,
        }
    }
}

/// Finds every bead in a frame. Holds its scratch images; reuse it between frames.
pub struct ParticleDetector {
    params: DetectorParams,
    background: FrameBackground,
    finder: BlobFinder,
    mask: Vec<u8>,
    blobs: Vec<Blob>,
    detections: Vec<Detection>,
}

/// Gap between two discs below which their fits see each other [px].
const NEIGHBOUR_GAP_PX: f64 = 12.0;

impl ParticleDetector {
    pub fn new(params: DetectorParams) -> Self {
        ParticleDetector {
            params,
            background: FrameBackground::default(),
            finder: BlobFinder::default(),
            mask: Vec::new(),
            blobs: Vec::new(),
            detections: Vec::new(),
        }
    }

    pub fn params(&self) -> &DetectorParams {
        &self.params
    }

    /// Every bead in `frame`, in no particular order.
    pub fn detect(&mut self, frame: &Frame) -> Result<&[Detection], VisionError> {
        let limits = self.params.limits;
        self.background.compute(frame, 2.0 * limits.max_radius_px)?;
        let bg = &self.background;
        bg.dark_mask(self.params.depth_fraction, &mut self.mask);
        let scale = Vector2::new(
            frame.width as f64 / bg.half_width as f64,
            frame.height as f64 / bg.half_height as f64,
        );
        self.blobs.clear();
        let placement = MaskPlacement {
            scale,
            offset_px: Vector2::zeros(),
        };
        let size = (bg.half_width, bg.half_height);
        self.finder
            .find(&self.mask, size, placement, &limits, &mut self.blobs)?;
        let seeds: Vec<DiscSeed> = self
            .blobs
            .iter()
            .map(|b| DiscSeed {
                centre_px: b.centre_px,
                radius_px: b.radius_px,
            })
            .collect();
        let mut fits: Vec<Option<DiscFit>> = (0..seeds.len())
            .map(|i| fit_disc(frame, &seeds[i], &neighbours(&seeds, i)).ok())
            .collect();
        // Second round for crowded beads, with the neighbours' fitted discs.
        let fitted: Vec<DiscSeed> = seeds
            .iter()
            .zip(&fits)
            .map(|(s, f)| match f {
                Some(f) => DiscSeed {
                    centre_px: f.centre_px,
                    radius_px: f.radius_px,
                },
                None => *s,
            })
            .collect();
        for i in 0..seeds.len() {
            if fits[i].is_some() && !neighbours(&fitted, i).is_empty() {
                fits[i] = fit_disc(frame, &fitted[i], &neighbours(&fitted, i)).ok();
            }
        }
        self.detections.clear();
        for (blob, fit) in self.blobs.iter().zip(&fits) {
            let Some(fit) = fit else { continue };
            if !accept(fit, blob, &self.params) {
                continue;
            }
            let detection = Detection {
                x_px: fit.centre_px.x,
                y_px: fit.centre_px.y,
                area_px: blob.area_px,
                err_px: fit.err_px,
                radius_px: fit.radius_px,
                seq: frame.seq,
                timestamp_s: frame.timestamp_s,
            };
            // One bead fitted twice (a blob split too eagerly): keep the better fit.
            match self.detections.iter_mut().find(|d| {
                (d.position_px() - detection.position_px()).norm()
                    < 0.5 * d.radius_px.min(detection.radius_px)
            }) {
                Some(existing) if existing.err_px > detection.err_px => *existing = detection,
                Some(_) => {}
                None => self.detections.push(detection),
            }
        }
        Ok(&self.detections)
    }
}

/// The discs near disc `i` (close enough to reach its fitting annulus).
fn neighbours(seeds: &[DiscSeed], i: usize) -> Vec<DiscSeed> {
    let me = seeds[i];
    seeds
        .iter()
        .enumerate()
        .filter(|&(j, s)| {
            j != i
                && (s.centre_px - me.centre_px).norm()
                    < s.radius_px + me.radius_px + NEIGHBOUR_GAP_PX
        })
        .map(|(_, s)| *s)
        .collect()
}

/// A fit is a bead when it stayed near its blob, has a bead's size and is precise enough.
pub(crate) fn accept(fit: &DiscFit, blob: &Blob, params: &DetectorParams) -> bool {
    let moved = (fit.centre_px - blob.centre_px).norm();
    moved <= (0.5 * blob.radius_px).max(4.0)
        && fit.radius_px >= 0.8 * params.limits.min_radius_px
        && fit.radius_px <= 1.25 * params.limits.max_radius_px
        && fit.err_px <= params.max_error_px
}
