//! Camera frames for each WebSocket client at the size, quality and rate it asked for
//! (`{"type": "subscribe", "frames": {"max_fps", "scale", "quality"}}`).
//!
//! One encode per distinct (size, quality) in use, shared by every client that asked for it:
//! the loop's own full-size JPEG is reused as it is; any other setting gets a task that
//! re-encodes the loop's newest frame on the blocking pool (never on the loop thread, never on
//! an async worker), newest wins, and ends when its last client leaves. The rate is per client
//! ([`RateGate`]), so ten viewers at 10 fps and one at 5 fps share one half-size encode.
//!
//! Viewers choose among fixed variants only: the three sizes of [`SCALES`] at the loop's JPEG
//! quality, so all viewers together cost at most two encodes beside the loop's own (issue 24
//! item 4: 60 anonymous sockets asking for distinct qualities had started 60). Operators may
//! ask for another quality. A session asking for no frames (`max_fps` 0) starts none.

use std::collections::HashMap;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use bytes::Bytes;
use serde::{Deserialize, Serialize};
use tokio::sync::watch;
use utoipa::ToSchema;

use super::ws::frame_message;
use crate::rig::image_file::encode_jpeg_scaled;
use crate::runtime::EncodedFrame;

/// The sizes a client may ask for, relative to the camera image.
pub const SCALES: [f64; 3] = [1.0, 0.5, 0.25];

/// The integer shrink factor of a relative size: 1 → 1, 0.5 → 2, 0.25 → 4.
pub fn scale_divisor(scale: f64) -> Result<u32, String> {
    SCALES
        .iter()
        .position(|&s| s == scale)
        .map(|k| 1 << k)
        .ok_or_else(|| format!("must be 1, 0.5 or 0.25 (of the camera image), got {scale}"))
}

/// The slowest rate a client may ask for, frames or telemetry, when it asks for any [Hz]: a
/// slower one is refused by name (a rate of 1e-300 made a gap no clock holds, 1e-6 a session
/// that slept for days).
pub const MIN_RATE_HZ: f64 = 0.1;

/// What a session may ask for.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FrameLimits {
    /// The stream rate: the most frames per second [Hz].
    pub most_fps: f64,
    /// The one quality viewers get (the loop's); `None`: any (operators).
    pub fixed_quality: Option<u32>,
}

impl FrameLimits {
    pub fn of(state: &super::AppState, role: super::auth::Role) -> FrameLimits {
        let c = &state.config.control_loop;
        FrameLimits {
            most_fps: c.stream_fps,
            fixed_quality: (role == super::auth::Role::Viewer).then_some(c.jpeg_quality),
        }
    }
}

/// What a client asks for; a field left out keeps its present value.
#[derive(Clone, Debug, Default, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct FrameRequest {
    /// Frames per second at most: 0 for none (a hidden tab), else from 0.1 to the stream rate
    /// [Hz].
    pub max_fps: Option<f64>,
    /// Size relative to the camera image: 1, 0.5 or 0.25.
    pub scale: Option<f64>,
    /// JPEG quality, 1 to 100; viewers only the stream's own (hello's `frames.quality`).
    pub quality: Option<u32>,
}

/// The frames a session gets now.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, ToSchema)]
pub struct FrameSetting {
    /// Frames per second at most, 0 for none [Hz].
    pub max_fps: f64,
    /// Size relative to the camera image.
    pub scale: f64,
    /// JPEG quality (1-100).
    pub quality: u32,
}

impl FrameSetting {
    /// `request` applied over `self`, or what is wrong with it (the field's name first).
    pub fn updated(
        &self,
        request: &FrameRequest,
        limits: &FrameLimits,
    ) -> Result<Self, (String, String)> {
        let most_fps = limits.most_fps;
        let mut next = *self;
        if let Some(fps) = request.max_fps {
            if !fps.is_finite() || !(fps == 0.0 || (MIN_RATE_HZ..=most_fps).contains(&fps)) {
                return Err((
                    "frames.max_fps".into(),
                    format!("must be 0 (no frames) or from {MIN_RATE_HZ} to {most_fps} (the stream rate) per second, got {fps}"),
                ));
            }
            next.max_fps = fps;
        }
        if let Some(scale) = request.scale {
            scale_divisor(scale).map_err(|why| ("frames.scale".to_string(), why))?;
            next.scale = scale;
        }
        if let Some(q) = request.quality {
            if !(1..=100).contains(&q) {
                return Err((
                    "frames.quality".into(),
                    format!("must be a JPEG quality from 1 to 100, got {q}"),
                ));
            }
            if let Some(fixed) = limits.fixed_quality.filter(|f| *f != q) {
                return Err((
                    "frames.quality".into(),
                    format!("viewers get the stream's own quality, {fixed}, at a size of 1, 0.5 or 0.25 (fixed variants, shared by every viewer); got {q}"),
                ));
            }
            next.quality = q;
        }
        Ok(next)
    }

    fn key(&self) -> StreamKey {
        StreamKey {
            divisor: scale_divisor(self.scale).unwrap_or(1),
            quality: self.quality,
        }
    }
}

/// One distinct encode.
#[derive(Clone, Copy, Debug, Hash, PartialEq, Eq)]
struct StreamKey {
    divisor: u32,
    quality: u32,
}

/// Every stream in use, by setting.
pub struct FrameStreams {
    source: watch::Receiver<Option<Arc<EncodedFrame>>>,
    loop_quality: u32,
    /// The loop's own encode as frame messages.
    full: watch::Receiver<Option<Bytes>>,
    others: Mutex<HashMap<StreamKey, watch::Sender<Option<Bytes>>>>,
}

impl FrameStreams {
    /// Streams over the loop's frames; `loop_quality` is the quality the loop encodes at.
    /// Must be called inside a tokio runtime (it starts the full-size task).
    pub fn new(source: watch::Receiver<Option<Arc<EncodedFrame>>>, loop_quality: u32) -> Arc<Self> {
        let (full_tx, full) = watch::channel::<Option<Bytes>>(None);
        let mut frames = source.clone();
        tokio::spawn(async move {
            while frames.changed().await.is_ok() {
                let message = frames
                    .borrow_and_update()
                    .as_ref()
                    .map(|f| frame_message(f.timestamp_ns, &f.jpeg));
                if full_tx.send(message).is_err() {
                    break;
                }
            }
        });
        Arc::new(FrameStreams {
            source,
            loop_quality,
            full,
            others: Mutex::new(HashMap::new()),
        })
    }

    /// The frame messages of `setting` (its size and quality; the rate is the client's).
    pub fn subscribe(self: &Arc<Self>, setting: &FrameSetting) -> watch::Receiver<Option<Bytes>> {
        let key = setting.key();
        if key.divisor == 1 && key.quality == self.loop_quality {
            return self.full.clone();
        }
        let mut others = self.others.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(tx) = others.get(&key) {
            return tx.subscribe();
        }
        let (tx, rx) = watch::channel(None);
        others.insert(key, tx.clone());
        tokio::spawn(run_stream(self.clone(), key, tx));
        rx
    }

    /// Encodes running besides the loop's own (one per distinct setting in use).
    pub fn extra_encodes(&self) -> usize {
        self.others.lock().unwrap_or_else(|e| e.into_inner()).len()
    }
}

/// Re-encode each newest frame for `key` until no client is left.
async fn run_stream(streams: Arc<FrameStreams>, key: StreamKey, tx: watch::Sender<Option<Bytes>>) {
    let mut source = streams.source.clone();
    source.mark_changed();
    loop {
        tokio::select! {
            _ = tx.closed() => {
                let mut others = streams.others.lock().unwrap_or_else(|e| e.into_inner());
                // A client may have subscribed since: it holds a receiver, so go on.
                if tx.receiver_count() == 0 {
                    others.remove(&key);
                    return;
                }
            }
            changed = source.changed() => {
                if changed.is_err() {
                    return;
                }
                let Some(encoded) = source.borrow_and_update().clone() else { continue };
                let frame = encoded.frame.clone();
                let job = tokio::task::spawn_blocking(move || {
                    encode_jpeg_scaled(&frame, key.quality, key.divisor)
                });
                match job.await {
                    Ok(Ok(jpeg)) => {
                        tx.send_replace(Some(frame_message(encoded.timestamp_ns, &jpeg)));
                    }
                    Ok(Err(e)) => tracing::warn!(error = %e, "frame not encoded for a stream"),
                    Err(e) => tracing::warn!(error = %e, "frame encoder task failed"),
                }
            }
        }
    }
}

/// A client's frame rate: lets a frame through when the next one is due. Frames come at the
/// loop's stream rate, so a due time a little early still counts (a quarter of the gap), or
/// 10 fps from a 30 fps stream would come out at 7.5.
pub struct RateGate {
    gap: Option<Duration>,
    due: Option<Instant>,
}

impl RateGate {
    /// `max_fps` 0 lets nothing through; at or above the stream rate everything.
    pub fn new(max_fps: f64) -> Self {
        RateGate {
            gap: (max_fps > 0.0).then(|| Duration::from_secs_f64(1.0 / max_fps)),
            due: None,
        }
    }

    /// No frames at all (max_fps 0).
    pub fn closed(&self) -> bool {
        self.gap.is_none()
    }

    /// Whether a frame arriving at `now` is sent.
    pub fn pass(&mut self, now: Instant) -> bool {
        let Some(gap) = self.gap else { return false };
        if let Some(due) = self.due {
            if now + gap / 4 < due {
                return false;
            }
            // After a pause the next frames are not sent in a burst.
            self.due = Some((due + gap).max(now));
        } else {
            self.due = Some(now + gap);
        }
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scales_are_one_half_and_a_quarter_only() {
        assert_eq!(scale_divisor(1.0), Ok(1));
        assert_eq!(scale_divisor(0.5), Ok(2));
        assert_eq!(scale_divisor(0.25), Ok(4));
        let err = scale_divisor(0.3).unwrap_err();
        assert!(err.contains("0.3"), "{err}");
    }

    #[test]
    fn a_bad_request_names_its_field_and_changes_nothing() {
        let now = FrameSetting {
            max_fps: 30.0,
            scale: 1.0,
            quality: 80,
        };
        let bad = FrameRequest {
            max_fps: Some(10.0),
            scale: Some(0.3),
            quality: None,
        };
        let operator = FrameLimits {
            most_fps: 30.0,
            fixed_quality: None,
        };
        let viewer = FrameLimits {
            fixed_quality: Some(80),
            ..operator
        };
        let (field, why) = now.updated(&bad, &operator).unwrap_err();
        assert_eq!(field, "frames.scale");
        assert!(why.contains("0.3"));
        let too_fast = FrameRequest {
            max_fps: Some(31.0),
            ..Default::default()
        };
        assert_eq!(
            now.updated(&too_fast, &operator).unwrap_err().0,
            "frames.max_fps"
        );
        for tiny in [1e-300, 1e-6, 0.09] {
            let slow = FrameRequest {
                max_fps: Some(tiny),
                ..Default::default()
            };
            assert_eq!(
                now.updated(&slow, &operator).unwrap_err().0,
                "frames.max_fps",
                "{tiny}"
            );
        }
        let q = FrameRequest {
            quality: Some(0),
            ..Default::default()
        };
        assert_eq!(now.updated(&q, &operator).unwrap_err().0, "frames.quality");
        let other_quality = FrameRequest {
            quality: Some(50),
            ..Default::default()
        };
        let (field, why) = now.updated(&other_quality, &viewer).unwrap_err();
        assert_eq!(field, "frames.quality");
        assert!(why.contains("80"), "{why}");
        let fine = FrameRequest {
            max_fps: Some(0.0),
            scale: Some(0.25),
            quality: Some(50),
        };
        let next = now.updated(&fine, &operator).unwrap();
        assert_eq!((next.max_fps, next.scale, next.quality), (0.0, 0.25, 50));
    }

    #[test]
    fn the_gate_passes_ten_of_thirty_frames_a_second() {
        let start = Instant::now();
        let mut gate = RateGate::new(10.0);
        // One virtual second of frames at 30 Hz.
        let passed = (0..30)
            .filter(|k| gate.pass(start + Duration::from_secs_f64(*k as f64 / 30.0)))
            .count();
        assert_eq!(passed, 10);
        let mut all = RateGate::new(30.0);
        let passed = (0..30)
            .filter(|k| all.pass(start + Duration::from_secs_f64(*k as f64 / 30.0)))
            .count();
        assert_eq!(passed, 30);
        let mut none = RateGate::new(0.0);
        assert!(none.closed());
        assert!(!none.pass(start));
    }
}
