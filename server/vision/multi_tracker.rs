//! [`MultiTracker`]: every bead in the frame, with ids that stay with their bead.
//!
//! Each frame: full-frame detection ([`super::particle_detector`]); each track predicts its
//! position with a constant velocity per frame; detections are assigned to tracks by the
//! gated minimum-cost assignment ([`super::assignment`], cost = squared distance to the
//! prediction, gate `tracker.assignment_gate_px`); unmatched detections start new tracks,
//! tracks unseen for more than `tracker.max_missed_frames` frames are dropped. The operator
//! picks the bead to steer by its id; the others are shown.
//!
//! Pure apart from OpenCV calls; imports nothing from tokio, axum, serialport or wgpu.

use nalgebra::Vector2;

use super::assignment::assign;
use super::particle_detector::{DetectorParams, ParticleDetector};
use super::vision_config::TrackerConfig;
use super::{Detection, VisionError};
use crate::frame::Frame;

/// One bead followed over frames.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Track {
    /// Stable id, from 0, never reused.
    pub id: u32,
    /// The latest detection (from this frame when `misses` is 0).
    pub detection: Detection,
    /// Displacement per frame, smoothed [px/frame].
    pub velocity_px_per_frame: Vector2<f64>,
    /// Frames this track has been matched in.
    pub hits: u32,
    /// Consecutive frames without a match (0 = seen in this frame).
    pub misses: u32,
}

impl Track {
    /// Where the track expects its bead in the next frame [px].
    pub fn predicted_px(&self) -> Vector2<f64> {
        self.detection.position_px() + self.velocity_px_per_frame * (self.misses as f64 + 1.0)
    }
}

pub struct MultiTracker {
    detector: ParticleDetector,
    tracks: Vec<Track>,
    next_id: u32,
    gate_px: f64,
    max_missed_frames: u32,
}

impl MultiTracker {
    pub fn new(config: &TrackerConfig, um_per_px: f64) -> Self {
        MultiTracker {
            detector: ParticleDetector::new(DetectorParams::from_config(config, um_per_px)),
            tracks: Vec::new(),
            next_id: 0,
            gate_px: config.assignment_gate_px,
            max_missed_frames: config.max_missed_frames,
        }
    }

    /// The tracks, by id; those with `misses > 0` were not seen in the latest frame.
    pub fn tracks(&self) -> &[Track] {
        &self.tracks
    }

    /// Detect, assign, and return the tracks after `frame`.
    pub fn update(&mut self, frame: &Frame) -> Result<&[Track], VisionError> {
        let detections: Vec<Detection> = self.detector.detect(frame)?.to_vec();
        let predicted: Vec<Vector2<f64>> = self.tracks.iter().map(Track::predicted_px).collect();
        let gate2 = self.gate_px * self.gate_px;
        let matches = assign(
            self.tracks.len(),
            detections.len(),
            |i, j| {
                let d2 = (detections[j].position_px() - predicted[i]).norm_squared();
                (d2 <= gate2).then_some(d2)
            },
            gate2,
        );
        let mut used = vec![false; detections.len()];
        for (track, m) in self.tracks.iter_mut().zip(&matches) {
            match m {
                Some(j) => {
                    used[*j] = true;
                    let d = detections[*j];
                    let step = (d.position_px() - track.detection.position_px())
                        / (track.misses as f64 + 1.0);
                    track.velocity_px_per_frame = if track.hits <= 1 {
                        step
                    } else {
                        0.5 * track.velocity_px_per_frame + 0.5 * step
                    };
                    track.detection = d;
                    track.hits = track.hits.saturating_add(1);
                    track.misses = 0;
                }
                None => track.misses = track.misses.saturating_add(1),
            }
        }
        let max_missed = self.max_missed_frames;
        self.tracks.retain(|t| t.misses <= max_missed);
        for (d, used) in detections.iter().zip(used) {
            if !used {
                self.tracks.push(Track {
                    id: self.next_id,
                    detection: *d,
                    velocity_px_per_frame: Vector2::zeros(),
                    hits: 1,
                    misses: 0,
                });
                self.next_id = self.next_id.saturating_add(1);
            }
        }
        Ok(&self.tracks)
    }
}
