//! [`OpencvCamera`]: frames from OpenCV's `VideoCapture`: a camera device by index, a video
//! file, or a stream URL.
//!
//! `VideoCapture` can block (a device that stops delivering, a stream that stalls, an open
//! that never answers), and the control loop must never hang on it. So the capture lives on
//! its own thread, which opens the source, reads frames, converts them to 8-bit grey and hands
//! them over through a small queue; [`Camera::next_frame`] waits on that queue with a timeout
//! and returns a typed [`RigError`]: `Timeout` when nothing arrived in time, `Disconnected`
//! when the source failed to open or ended, `Protocol` for frames it cannot use. A stuck
//! capture thread is left behind (told to stop), never joined.
//!
//! - Files deliver every frame in order (the reader waits when the queue is full); their
//!   timestamp is the frame's media time. At the end, `next_frame` reports `Disconnected`
//!   and [`OpencvCamera::ended`] turns true.
//! - Devices and URLs are live: when the loop falls behind, the oldest queued frame is
//!   dropped, so the loop always sees the newest. Timestamps are seconds since the source
//!   was opened (monotonic clock), taken when the frame arrived.
//! - `seq` counts frames read from the source from 0 (a dropped live frame leaves a gap).
//!
//! Imports nothing from tokio, axum, serialport or wgpu.

use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use std::sync::{mpsc, Arc, Condvar, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use opencv::core::{Mat, Vector, CV_16U, CV_8U};
use opencv::imgproc;
use opencv::prelude::*;
use opencv::videoio::{self, VideoCapture};

use super::{Camera, RigError};
use crate::frame::Frame;

/// Where the frames come from.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum VideoSource {
    /// A camera device (`/dev/video<N>` on Linux).
    Device(i32),
    /// A video file.
    File(PathBuf),
    /// A stream (`rtsp://`, `http://`, ...).
    Url(String),
}

impl VideoSource {
    /// An existing path is a file; otherwise a plain number is a device index and text with
    /// `://` a URL; anything else a file (which will fail to open with a clear error).
    pub fn parse(text: &str) -> VideoSource {
        if Path::new(text).exists() {
            VideoSource::File(PathBuf::from(text))
        } else if let Ok(index) = text.trim().parse::<i32>() {
            VideoSource::Device(index)
        } else if text.contains("://") {
            VideoSource::Url(text.to_string())
        } else {
            VideoSource::File(PathBuf::from(text))
        }
    }

    pub fn describe(&self) -> String {
        match self {
            VideoSource::Device(i) => format!("camera device {i}"),
            VideoSource::File(p) => format!("video file {}", p.display()),
            VideoSource::Url(u) => format!("stream {u}"),
        }
    }

    fn is_live(&self) -> bool {
        !matches!(self, VideoSource::File(_))
    }
}

/// How long to wait.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CaptureOptions {
    /// For the source to open [ms]. Default 10000.
    pub open_timeout_ms: u64,
    /// For each frame [ms]. Default 2000.
    pub frame_timeout_ms: u64,
}

impl Default for CaptureOptions {
    fn default() -> Self {
        CaptureOptions {
            open_timeout_ms: 10_000,
            frame_timeout_ms: 2_000,
        }
    }
}

/// Frames queued between the capture thread and the loop.
const QUEUE_CAPACITY: usize = 4;

#[derive(Default)]
struct Queue {
    frames: VecDeque<Frame>,
    /// Why the capture stopped, once it has.
    end: Option<RigError>,
    /// The camera was dropped: the capture thread should stop.
    stop: bool,
}

#[derive(Default)]
struct Shared {
    queue: Mutex<Queue>,
    changed: Condvar,
}

fn lock(shared: &Shared) -> MutexGuard<'_, Queue> {
    shared.queue.lock().unwrap_or_else(|e| e.into_inner())
}

/// A `VideoCapture` source behind the [`Camera`] seam.
pub struct OpencvCamera {
    device: String,
    shared: Arc<Shared>,
    frame_timeout: Duration,
    ended: bool,
}

impl OpencvCamera {
    /// Open `source`; fails with `Disconnected` when it cannot be opened and `Timeout` when it
    /// does not answer within `options.open_timeout_ms`.
    pub fn open(source: VideoSource, options: CaptureOptions) -> Result<OpencvCamera, RigError> {
        let device = source.describe();
        let shared = Arc::new(Shared::default());
        let (opened_tx, opened_rx) = mpsc::channel::<Result<(), String>>();
        let thread_shared = shared.clone();
        let thread_source = source.clone();
        let open_ms = options.open_timeout_ms.min(i32::MAX as u64) as i32;
        std::thread::Builder::new()
            .name("opencv-capture".to_string())
            .spawn(move || capture(thread_source, open_ms, opened_tx, thread_shared))
            .map_err(|e| RigError::Disconnected {
                device: device.clone(),
                reason: format!("cannot start the capture thread: {e}"),
            })?;
        // The open itself may hang inside a backend: wait a little longer than its own timeout.
        let waited = Duration::from_millis(options.open_timeout_ms.saturating_add(1000));
        match opened_rx.recv_timeout(waited) {
            Ok(Ok(())) => Ok(OpencvCamera {
                device,
                shared,
                frame_timeout: Duration::from_millis(options.frame_timeout_ms),
                ended: false,
            }),
            Ok(Err(reason)) => Err(RigError::Disconnected { device, reason }),
            Err(_) => {
                lock(&shared).stop = true;
                Err(RigError::Timeout {
                    device,
                    waited_ms: waited.as_millis() as u64,
                })
            }
        }
    }

    /// The source has ended (a file at its end, or a live source that stopped for good).
    pub fn ended(&self) -> bool {
        self.ended
    }

    pub fn device(&self) -> &str {
        &self.device
    }
}

impl Drop for OpencvCamera {
    fn drop(&mut self) {
        lock(&self.shared).stop = true;
        self.shared.changed.notify_all();
    }
}

impl Camera for OpencvCamera {
    fn next_frame(&mut self) -> Result<Frame, RigError> {
        let deadline = Instant::now() + self.frame_timeout;
        let mut queue = lock(&self.shared);
        loop {
            if let Some(frame) = queue.frames.pop_front() {
                drop(queue);
                self.shared.changed.notify_all();
                return Ok(frame);
            }
            if let Some(end) = &queue.end {
                self.ended = true;
                return Err(end.clone());
            }
            let now = Instant::now();
            if now >= deadline {
                return Err(RigError::Timeout {
                    device: self.device.clone(),
                    waited_ms: self.frame_timeout.as_millis() as u64,
                });
            }
            queue = self
                .shared
                .changed
                .wait_timeout(queue, deadline - now)
                .unwrap_or_else(|e| e.into_inner())
                .0;
        }
    }
}

/// The capture thread: open, then read until the end, an error, or `stop`.
fn capture(
    source: VideoSource,
    open_timeout_ms: i32,
    opened: mpsc::Sender<Result<(), String>>,
    shared: Arc<Shared>,
) {
    let device = source.describe();
    let params = Vector::<i32>::from_slice(&[
        videoio::CAP_PROP_OPEN_TIMEOUT_MSEC,
        open_timeout_ms,
        videoio::CAP_PROP_READ_TIMEOUT_MSEC,
        open_timeout_ms,
    ]);
    let capture = match &source {
        VideoSource::Device(index) => {
            VideoCapture::new_with_params(*index, videoio::CAP_ANY, &params)
        }
        VideoSource::File(path) => {
            VideoCapture::from_file_with_params(path, videoio::CAP_ANY, &params)
        }
        VideoSource::Url(url) => {
            VideoCapture::from_file_with_params(url, videoio::CAP_ANY, &params)
        }
    };
    let mut capture = match capture {
        Ok(c) if c.is_opened().unwrap_or(false) => c,
        Ok(_) => {
            let _ = opened.send(Err(match &source {
                VideoSource::File(p) if !p.exists() => "no such file".to_string(),
                _ => "OpenCV could not open it (no such device, unreadable format or unreachable stream)".to_string(),
            }));
            return;
        }
        Err(e) => {
            let _ = opened.send(Err(e.message));
            return;
        }
    };
    if opened.send(Ok(())).is_err() {
        return;
    }
    let started = Instant::now();
    let live = source.is_live();
    let fps = capture.get(videoio::CAP_PROP_FPS).unwrap_or(0.0);
    let mut raw = Mat::default();
    let mut seq: u64 = 0;
    loop {
        if lock(&shared).stop {
            return;
        }
        let end = match capture.read(&mut raw) {
            Ok(true) => {
                let timestamp_s = if live {
                    started.elapsed().as_secs_f64()
                } else {
                    media_time_s(&capture, seq, fps)
                };
                match grey_frame(&raw, seq, timestamp_s) {
                    Ok(frame) => {
                        if !push(&shared, frame, live) {
                            return;
                        }
                        seq += 1;
                        continue;
                    }
                    Err(message) => RigError::Protocol {
                        device: device.clone(),
                        message,
                    },
                }
            }
            Ok(false) => RigError::Disconnected {
                device: device.clone(),
                reason: if live {
                    format!("stopped delivering frames after {seq}")
                } else {
                    format!("end of video after {seq} frames")
                },
            },
            Err(e) => RigError::Protocol {
                device: device.clone(),
                message: e.message,
            },
        };
        lock(&shared).end = Some(end);
        shared.changed.notify_all();
        return;
    }
}

/// Queue a frame: live sources drop the oldest when full, files wait. `false` once stopped.
fn push(shared: &Shared, frame: Frame, live: bool) -> bool {
    let mut queue = lock(shared);
    while queue.frames.len() >= QUEUE_CAPACITY && !queue.stop {
        if live {
            queue.frames.pop_front();
        } else {
            queue = shared
                .changed
                .wait_timeout(queue, Duration::from_millis(200))
                .unwrap_or_else(|e| e.into_inner())
                .0;
        }
    }
    if queue.stop {
        return false;
    }
    queue.frames.push_back(frame);
    drop(queue);
    shared.changed.notify_all();
    true
}

/// The media time of the frame just read [s]; from the frame rate when the container has none.
fn media_time_s(capture: &VideoCapture, seq: u64, fps: f64) -> f64 {
    let ms = capture.get(videoio::CAP_PROP_POS_MSEC).unwrap_or(-1.0);
    if (ms.is_finite() && ms > 0.0) || (seq == 0 && ms == 0.0) {
        ms * 1e-3
    } else if fps.is_finite() && fps > 0.0 {
        seq as f64 / fps
    } else {
        seq as f64
    }
}

/// Any 8- or 16-bit, 1-, 3- or 4-channel image as an 8-bit grey frame.
fn grey_frame(raw: &Mat, seq: u64, timestamp_s: f64) -> Result<Frame, String> {
    let mut grey = Mat::default();
    let converted = match raw.channels() {
        1 => None,
        3 => Some(imgproc::COLOR_BGR2GRAY),
        4 => Some(imgproc::COLOR_BGRA2GRAY),
        n => return Err(format!("frames with {n} channels are not supported")),
    };
    let one = match converted {
        Some(code) => {
            imgproc::cvt_color(raw, &mut grey, code, 0).map_err(|e| e.message)?;
            &grey
        }
        None => raw,
    };
    let mut bytes = Mat::default();
    let eight = match one.depth() {
        d if d == CV_8U => one,
        d if d == CV_16U => {
            one.convert_to(&mut bytes, CV_8U, 1.0 / 257.0, 0.0)
                .map_err(|e| e.message)?;
            &bytes
        }
        d => return Err(format!("pixel depth {d} is not supported (8 or 16 bit)")),
    };
    let (rows, cols) = (eight.rows(), eight.cols());
    if rows <= 0 || cols <= 0 {
        return Err("empty frame".to_string());
    }
    let mut data = Vec::with_capacity(rows as usize * cols as usize);
    if eight.is_continuous() {
        data.extend_from_slice(eight.data_bytes().map_err(|e| e.message)?);
    } else {
        for r in 0..rows {
            let row: &[u8] = eight.at_row::<u8>(r).map_err(|e| e.message)?;
            data.extend_from_slice(&row[..cols as usize]);
        }
    }
    Ok(Frame {
        width: cols as u32,
        height: rows as u32,
        data,
        seq,
        timestamp_s,
    })
}
