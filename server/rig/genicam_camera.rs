//! [`GenicamCamera`]: frames from a GenICam camera (GigE Vision, USB3 Vision) through Aravis
//! (the `aravis` crate over Debian's `libaravis-0.8`), behind the [`Camera`] seam.
//!
//! Why Aravis itself and not GStreamer's `aravissrc` through OpenCV: the camera's own features
//! are set by name and read back (pixel format, ROI, exposure, gain, frame rate: a value the
//! camera refuses is an error naming the `[genicam]` key, never a silent fallback), each frame
//! keeps the camera's timestamp and frame id (an OpenCV `VideoCapture` hands over pixels only),
//! and a camera that stops answering is told apart from a late frame.
//!
//! - Opening (`open`): find the camera (`genicam.device_id`, else the first), apply the
//!   settings, check that its image is `[camera]`'s size (the pixel transform assumes it), queue
//!   [`STREAM_BUFFERS`] buffers and start a continuous acquisition.
//! - Each frame: the stream's newest complete buffer (older complete ones are handed back
//!   unread, so a loop that fell behind sees the newest, as with OpenCV's live sources);
//!   incomplete buffers (lost packets) are counted and skipped. `timestamp_s` is the camera's
//!   own timestamp (its clock, in seconds since the first frame) — when a camera reports none
//!   (0), the host's arrival time. `seq` counts the camera's frames from the first, from its
//!   frame ids, so a frame it sent that never arrived whole leaves a gap.
//! - A lost camera: GigE Vision cameras are watched by Aravis's heartbeat, whose
//!   `control-lost` signal turns the next read into `Disconnected`; nothing arriving within
//!   `frame_timeout` is a `Timeout`. The loop latches either as a camera fault and zeroes the
//!   coils, as for every camera.
//!
//! Aravis's device list is global state: every call that touches it (listing, opening) holds
//! [`ARAVIS`].

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use aravis::prelude::*;
use aravis::{Buffer, BufferStatus, PixelFormat, Stream};

use super::{Camera, RigError};
use crate::config::genicam_config::Roi;
use crate::config::GenicamConfig;
use crate::frame::Frame;

/// Buffers queued on the stream: enough for a loop that falls a few frames behind.
pub const STREAM_BUFFERS: usize = 8;

/// Held around every call into Aravis's global device list (see [`aravis::get_device_list`]).
static ARAVIS: Mutex<()> = Mutex::new(());

/// One camera Aravis can see.
#[derive(Clone, Debug, PartialEq, Eq, serde::Serialize)]
pub struct DeviceInfo {
    /// What `genicam.device_id` takes.
    pub id: String,
    pub vendor: String,
    pub model: String,
    /// "GigEVision", "USB3Vision", ...
    pub protocol: String,
    /// A GigE Vision camera's IP address; empty for USB.
    pub address: String,
}

/// Every camera Aravis finds now (GigE Vision discovery on each interface, USB3 Vision).
pub fn list_devices() -> Vec<DeviceInfo> {
    let _global = ARAVIS.lock().unwrap_or_else(|e| e.into_inner());
    // SAFETY: Aravis's global device list is only touched while ARAVIS is held.
    let found = unsafe { aravis::get_device_list() };
    let text = |c: &std::ffi::CStr| c.to_string_lossy().into_owned();
    found
        .iter()
        .map(|d| DeviceInfo {
            id: text(&d.id),
            vendor: text(&d.vendor),
            model: text(&d.model),
            protocol: text(&d.protocol),
            address: text(&d.address),
        })
        .collect()
}

/// What the camera was set to, as it reads back after opening.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct GenicamSettings {
    pub device_id: String,
    pub vendor: String,
    pub model: String,
    pub serial: String,
    pub pixel_format: String,
    pub width: u32,
    pub height: u32,
    pub exposure_us: f64,
    pub gain_db: Option<f64>,
    pub frame_rate_hz: Option<f64>,
}

impl std::fmt::Display for GenicamSettings {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} {} (id {}, serial {}): {} x {} px {}, exposure {} us",
            self.vendor,
            self.model,
            self.device_id,
            self.serial,
            self.width,
            self.height,
            self.pixel_format,
            self.exposure_us
        )?;
        if let Some(g) = self.gain_db {
            write!(f, ", gain {g} dB")?;
        }
        if let Some(r) = self.frame_rate_hz {
            write!(f, ", {r} Hz")?;
        }
        Ok(())
    }
}

/// Why a camera could not be set up: a setting it refuses (the user's to fix) or the camera
/// itself (absent, not answering).
#[derive(Debug, thiserror::Error)]
pub enum GenicamError {
    /// A `[genicam]` value the camera does not accept; `key` is the config key.
    #[error("{key}: {message}")]
    Setting { key: String, message: String },
    #[error(transparent)]
    Rig(#[from] RigError),
}

impl GenicamError {
    fn setting(key: &str, message: impl Into<String>) -> GenicamError {
        GenicamError::Setting {
            key: key.to_string(),
            message: message.into(),
        }
    }
}

/// A GenICam camera behind the [`Camera`] seam.
pub struct GenicamCamera {
    camera: aravis::Camera,
    stream: Stream,
    settings: GenicamSettings,
    device: String,
    format: PixelFormat,
    frame_timeout: Duration,
    /// Set by Aravis's `control-lost` signal (the camera stopped answering its heartbeat).
    lost: Arc<AtomicBool>,
    /// The camera's first frame: its timestamp [ns] and frame id, the zero of `timestamp_s`
    /// and `seq`.
    first: Option<(u64, u64)>,
    /// The last frame id, to unwrap the 16-bit ids of GigE Vision 1.x.
    last_id: u64,
    /// Frames since the first.
    seq: u64,
    /// Whether the camera gives timestamps (a first frame stamped 0 says it does not).
    camera_clock: bool,
    /// Buffers that came back incomplete (lost packets) or not at all.
    incomplete: u64,
}

fn rig_error(device: &str, e: impl std::fmt::Display) -> RigError {
    RigError::Disconnected {
        device: device.to_string(),
        reason: e.to_string(),
    }
}

impl GenicamCamera {
    /// Find the camera `settings.device_id` names and set it up; `loop_rate_hz` is the frame
    /// rate when `frame_rate_hz` is 0, `image_size` `[camera]`'s width and height, which the
    /// camera's image must have. `frame_timeout`: the longest wait for one frame.
    pub fn open(
        settings: &GenicamConfig,
        loop_rate_hz: f64,
        image_size: (u32, u32),
        frame_timeout: Duration,
    ) -> Result<GenicamCamera, GenicamError> {
        let wanted = settings.device_id.trim();
        let device = if wanted.is_empty() {
            "GenICam camera (the first found)".to_string()
        } else {
            format!("GenICam camera {wanted}")
        };
        let camera = {
            let _global = ARAVIS.lock().unwrap_or_else(|e| e.into_inner());
            aravis::Camera::new((!wanted.is_empty()).then_some(wanted))
        }
        .map_err(|e| {
            let found = list_devices();
            let listed = if found.is_empty() {
                "Aravis finds no camera at all".to_string()
            } else {
                format!(
                    "Aravis finds: {}",
                    found
                        .iter()
                        .map(|d| format!("{} ({} {})", d.id, d.protocol, d.address))
                        .collect::<Vec<_>>()
                        .join(", ")
                )
            };
            rig_error(&device, format!("cannot open it ({e}); {listed}"))
        })?;
        let read = |what: &str, r: Result<aravis::glib::GString, aravis::glib::Error>| {
            r.map(|s| s.to_string())
                .map_err(|e| rig_error(&device, format!("cannot read its {what}: {e}")))
        };
        let device_id = read("device id", camera.device_id())?;
        let device = format!("GenICam camera {device_id}");
        let vendor = read("vendor", camera.vendor_name()).unwrap_or_default();
        let model = read("model", camera.model_name()).unwrap_or_default();
        let serial = read("serial number", camera.device_serial_number()).unwrap_or_default();
        apply_settings(&camera, settings, loop_rate_hz)?;
        let (_, _, width, height) = camera
            .region()
            .map_err(|e| rig_error(&device, format!("cannot read its region: {e}")))?;
        let (width, height) = (width.max(0) as u32, height.max(0) as u32);
        if (width, height) != image_size {
            return Err(GenicamError::setting(
                "camera.width_px",
                format!(
                    "the camera's image is {width} x {height} px but [camera] says {} x {}: set camera.width_px and camera.height_px to the camera's, or genicam.roi to a region of that size",
                    image_size.0, image_size.1
                ),
            ));
        }
        let pixel_format = read("pixel format", camera.pixel_format_as_string())?;
        let format = camera
            .pixel_format()
            .map_err(|e| rig_error(&device, format!("cannot read its pixel format: {e}")))?;
        let exposure_us = camera.exposure_time().unwrap_or(f64::NAN);
        let gain_db = camera.gain().ok();
        let frame_rate_hz = camera.frame_rate().ok();
        let payload = camera
            .payload()
            .map_err(|e| rig_error(&device, format!("cannot read its payload size: {e}")))?;
        if camera.is_gv_device() {
            // The largest packet the path to the camera carries (jumbo frames when the NIC has
            // them); a failure leaves the camera's default, which always works.
            if let Err(e) = camera.gv_auto_packet_size() {
                tracing::warn!("{device}: packet size negotiation failed ({e}); using its default");
            }
        }
        let stream = camera
            .create_stream()
            .map_err(|e| rig_error(&device, format!("cannot open its stream: {e}")))?;
        for _ in 0..STREAM_BUFFERS {
            stream.push_buffer(Buffer::new_allocate(payload as usize));
        }
        let lost = Arc::new(AtomicBool::new(false));
        if let Some(d) = camera.device() {
            let flag = lost.clone();
            d.connect_control_lost(move |_| flag.store(true, Ordering::SeqCst));
        }
        camera
            .set_acquisition_mode(aravis::AcquisitionMode::Continuous)
            .map_err(|e| rig_error(&device, format!("cannot set continuous acquisition: {e}")))?;
        camera
            .start_acquisition()
            .map_err(|e| rig_error(&device, format!("cannot start the acquisition: {e}")))?;
        let settings = GenicamSettings {
            device_id,
            vendor,
            model,
            serial,
            pixel_format,
            width,
            height,
            exposure_us,
            gain_db,
            frame_rate_hz,
        };
        tracing::info!("genicam: {settings}");
        Ok(GenicamCamera {
            camera,
            stream,
            settings,
            device,
            format,
            frame_timeout,
            lost,
            first: None,
            last_id: 0,
            seq: 0,
            camera_clock: true,
            incomplete: 0,
        })
    }

    /// What the camera is set to.
    pub fn settings(&self) -> &GenicamSettings {
        &self.settings
    }

    /// Buffers that arrived incomplete (lost packets) and were skipped.
    pub fn incomplete_frames(&self) -> u64 {
        self.incomplete
    }

    /// The newest complete buffer within `deadline`, older complete ones handed back.
    fn newest_buffer(&mut self, deadline: Instant) -> Result<Buffer, RigError> {
        loop {
            if self.lost.load(Ordering::SeqCst) {
                return Err(RigError::Disconnected {
                    device: self.device.clone(),
                    reason: "the camera stopped answering (Aravis lost its control channel)"
                        .to_string(),
                });
            }
            let now = Instant::now();
            if now >= deadline {
                return Err(RigError::Timeout {
                    device: self.device.clone(),
                    waited_ms: self.frame_timeout.as_millis() as u64,
                });
            }
            // Short waits, so a lost camera is reported within one of them.
            let wait = (deadline - now).min(Duration::from_millis(100));
            let Some(mut buffer) = self.stream.timeout_pop_buffer(wait.as_micros() as u64) else {
                continue;
            };
            while let Some(newer) = self.stream.try_pop_buffer() {
                if newer.status() == BufferStatus::Success {
                    self.stream
                        .push_buffer(std::mem::replace(&mut buffer, newer));
                } else {
                    self.incomplete += 1;
                    self.stream.push_buffer(newer);
                }
            }
            if buffer.status() == BufferStatus::Success {
                return Ok(buffer);
            }
            self.incomplete += 1;
            self.stream.push_buffer(buffer);
        }
    }

    /// The frame in `buffer`: the camera's timestamp and frame count, pixels as 8-bit grey.
    fn frame_of(&mut self, buffer: &Buffer) -> Result<Frame, RigError> {
        let protocol = |message: String| RigError::Protocol {
            device: self.device.clone(),
            message,
        };
        let (width, height) = (buffer.image_width(), buffer.image_height());
        if width <= 0 || height <= 0 {
            return Err(protocol(format!("a frame of {width} x {height} px")));
        }
        let (width, height) = (width as u32, height as u32);
        if (width, height) != (self.settings.width, self.settings.height) {
            return Err(protocol(format!(
                "a frame of {width} x {height} px from a camera set to {} x {}",
                self.settings.width, self.settings.height
            )));
        }
        let format = buffer.image_pixel_format();
        if format != self.format {
            return Err(protocol(format!(
                "a frame in pixel format {:#x}, not the {} it was set to",
                format.raw(),
                self.settings.pixel_format
            )));
        }
        let (x_padding, _) = buffer.image_padding();
        let (ptr, size) = buffer.data();
        if ptr.is_null() {
            return Err(protocol("a frame without data".to_string()));
        }
        // SAFETY: Aravis owns `size` bytes at `ptr` for as long as `buffer` lives and is not
        // pushed back to the stream; this borrow ends before either.
        let data = unsafe { std::slice::from_raw_parts(ptr as *const u8, size) };
        let pixels = to_grey(
            data,
            width,
            height,
            x_padding.max(0) as usize,
            &self.settings.pixel_format,
        )
        .map_err(protocol)?;
        let (stamp_ns, id) = (buffer.timestamp(), buffer.frame_id());
        let seq = if self.first.is_none() {
            self.camera_clock = stamp_ns != 0;
            if !self.camera_clock {
                tracing::warn!(
                    "{}: the camera stamps its frames 0; using the host's arrival times",
                    self.device
                );
            }
            self.last_id = id;
            0
        } else {
            self.next_seq(id)
        };
        let now_ns = if self.camera_clock {
            stamp_ns
        } else {
            buffer.system_timestamp()
        };
        let (first_ns, _) = *self.first.get_or_insert((now_ns, id));
        Ok(Frame {
            width,
            height,
            data: pixels,
            seq,
            timestamp_s: now_ns.saturating_sub(first_ns) as f64 * 1e-9,
        })
    }

    /// Frames since the first, from the camera's frame id (GigE Vision 1.x ids are 16 bits,
    /// 1..=65535, and wrap; a repeat or a step back counts as one frame).
    fn next_seq(&mut self, id: u64) -> u64 {
        let step = frame_id_step(self.last_id, id);
        self.last_id = id;
        self.seq += step;
        self.seq
    }
}

/// Frames between two ids: their difference, across a 16-bit wrap (GigE Vision 1.x skips 0);
/// a repeat or a step back (a camera restarted its count) counts as one.
pub fn frame_id_step(last: u64, id: u64) -> u64 {
    if id > last {
        id - last
    } else if last <= 0xFFFF && id <= 0xFFFF && last > 0xF000 && id < 0x1000 {
        0xFFFF - last + id
    } else {
        1
    }
}

/// Hand every buffer back and stop; the camera is free for the next program.
impl Drop for GenicamCamera {
    fn drop(&mut self) {
        if let Err(e) = self.camera.stop_acquisition() {
            if !self.lost.load(Ordering::SeqCst) {
                tracing::warn!("{}: stopping the acquisition: {e}", self.device);
            }
        }
    }
}

impl Camera for GenicamCamera {
    fn next_frame(&mut self) -> Result<Frame, RigError> {
        let deadline = Instant::now() + self.frame_timeout;
        let buffer = self.newest_buffer(deadline)?;
        let frame = self.frame_of(&buffer);
        self.stream.push_buffer(buffer);
        frame
    }
}

/// Set the camera to `settings`, each value checked against the camera's range first.
fn apply_settings(
    camera: &aravis::Camera,
    settings: &GenicamConfig,
    loop_rate_hz: f64,
) -> Result<(), GenicamError> {
    let formats: Vec<String> = camera
        .dup_available_pixel_formats_as_strings()
        .map(|v| v.iter().map(|s| s.to_string()).collect())
        .unwrap_or_default();
    if !formats.iter().any(|f| f == &settings.pixel_format) {
        return Err(GenicamError::setting(
            "genicam.pixel_format",
            format!(
                "the camera has no {} (it offers {})",
                settings.pixel_format,
                formats.join(", ")
            ),
        ));
    }
    camera
        .set_pixel_format_from_string(&settings.pixel_format)
        .map_err(|e| GenicamError::setting("genicam.pixel_format", e.to_string()))?;
    // The ROI, else the whole sensor (a camera keeps the last program's ROI otherwise).
    let roi = match settings.roi() {
        Some(roi) => roi,
        None => {
            let (w, h) = camera
                .sensor_size()
                .map_err(|e| GenicamError::setting("genicam.roi", e.to_string()))?;
            Roi {
                x: 0,
                y: 0,
                width: w.max(0) as u32,
                height: h.max(0) as u32,
            }
        }
    };
    set_roi(camera, roi)?;
    // Exposure: manual, within the camera's range.
    if camera.is_exposure_auto_available().unwrap_or(false) {
        camera
            .set_exposure_time_auto(aravis::Auto::Off)
            .map_err(|e| GenicamError::setting("genicam.exposure_us", e.to_string()))?;
    }
    let (lo, hi) = camera
        .exposure_time_bounds()
        .map_err(|e| GenicamError::setting("genicam.exposure_us", e.to_string()))?;
    within("genicam.exposure_us", settings.exposure_us, lo, hi, "us")?;
    camera
        .set_exposure_time(settings.exposure_us)
        .map_err(|e| GenicamError::setting("genicam.exposure_us", e.to_string()))?;
    // Gain: a camera without one is fine as long as none is asked for.
    if camera.is_gain_available().unwrap_or(false) {
        if camera.is_gain_auto_available().unwrap_or(false) {
            camera
                .set_gain_auto(aravis::Auto::Off)
                .map_err(|e| GenicamError::setting("genicam.gain_db", e.to_string()))?;
        }
        let (lo, hi) = camera
            .gain_bounds()
            .map_err(|e| GenicamError::setting("genicam.gain_db", e.to_string()))?;
        within("genicam.gain_db", settings.gain_db, lo, hi, "dB")?;
        camera
            .set_gain(settings.gain_db)
            .map_err(|e| GenicamError::setting("genicam.gain_db", e.to_string()))?;
    } else if settings.gain_db != 0.0 {
        return Err(GenicamError::setting(
            "genicam.gain_db",
            "the camera has no gain control: set 0",
        ));
    }
    let rate = settings.frame_rate_or(loop_rate_hz);
    let key = if settings.frame_rate_hz == 0.0 {
        "genicam.frame_rate_hz (0 = loop.rate_hz)"
    } else {
        "genicam.frame_rate_hz"
    };
    if !camera.is_frame_rate_available().unwrap_or(false) {
        return Err(GenicamError::setting(
            key,
            format!("the camera cannot be set to {rate} Hz: it has no frame rate control"),
        ));
    }
    let (lo, hi) = camera
        .frame_rate_bounds()
        .map_err(|e| GenicamError::setting(key, e.to_string()))?;
    within(key, rate, lo, hi, "Hz")?;
    camera
        .set_frame_rate(rate)
        .map_err(|e| GenicamError::setting(key, e.to_string()))?;
    Ok(())
}

/// The ROI: offsets to 0 first, so the size is free to change, then size, then offsets.
fn set_roi(camera: &aravis::Camera, roi: Roi) -> Result<(), GenicamError> {
    let e = |e: aravis::glib::Error| GenicamError::setting("genicam.roi", e.to_string());
    let (sensor_w, sensor_h) = camera.sensor_size().map_err(e)?;
    let (sensor_w, sensor_h) = (sensor_w.max(0) as u64, sensor_h.max(0) as u64);
    if u64::from(roi.x) + u64::from(roi.width) > sensor_w
        || u64::from(roi.y) + u64::from(roi.height) > sensor_h
    {
        return Err(GenicamError::setting(
            "genicam.roi",
            format!(
                "[{}, {}, {}, {}] does not fit the {sensor_w} x {sensor_h} px sensor",
                roi.x, roi.y, roi.width, roi.height
            ),
        ));
    }
    camera
        .set_region(
            roi.x as i32,
            roi.y as i32,
            roi.width as i32,
            roi.height as i32,
        )
        .map_err(e)?;
    let (x, y, w, h) = camera.region().map_err(e)?;
    if (x, y, w, h)
        != (
            roi.x as i32,
            roi.y as i32,
            roi.width as i32,
            roi.height as i32,
        )
    {
        return Err(GenicamError::setting(
            "genicam.roi",
            format!(
                "the camera took [{x}, {y}, {w}, {h}] for [{}, {}, {}, {}] (its steps: see `arv-tool-0.8 features`); choose one it takes",
                roi.x, roi.y, roi.width, roi.height
            ),
        ));
    }
    Ok(())
}

fn within(key: &str, value: f64, lo: f64, hi: f64, unit: &str) -> Result<(), GenicamError> {
    if value < lo || value > hi {
        return Err(GenicamError::setting(
            key,
            format!("the camera takes {lo} to {hi} {unit}, got {value}"),
        ));
    }
    Ok(())
}

/// 8-bit grey pixels of a `width` x `height` image in `format` (one of
/// [`crate::config::genicam_config::PIXEL_FORMATS`]); each line is followed by `x_padding`
/// bytes.
pub fn to_grey(
    data: &[u8],
    width: u32,
    height: u32,
    x_padding: usize,
    format: &str,
) -> Result<Vec<u8>, String> {
    let (w, h) = (width as usize, height as usize);
    let bits = match format {
        "Mono8" | "BayerRG8" | "BayerGR8" | "BayerGB8" | "BayerBG8" => 8,
        "Mono10" => 10,
        "Mono12" => 12,
        "Mono14" => 14,
        "Mono16" => 16,
        other => return Err(format!("pixel format {other} is not supported")),
    };
    let bytes_per_pixel = if bits == 8 { 1 } else { 2 };
    let stride = w * bytes_per_pixel + x_padding;
    let needed = stride * (h - 1) + w * bytes_per_pixel;
    if data.len() < needed {
        return Err(format!(
            "a {w} x {h} {format} frame of {} bytes (needs {needed})",
            data.len()
        ));
    }
    let mut grey = Vec::with_capacity(w * h);
    if bits == 8 {
        for row in 0..h {
            grey.extend_from_slice(&data[row * stride..row * stride + w]);
        }
    } else {
        let max = (1u32 << bits) - 1;
        for row in 0..h {
            let line = &data[row * stride..row * stride + 2 * w];
            grey.extend(line.chunks_exact(2).map(|p| {
                let v = u32::from(u16::from_le_bytes([p[0], p[1]])).min(max);
                ((v * 255 + max / 2) / max) as u8
            }));
        }
    }
    if format.starts_with("Bayer") {
        grey = bayer_to_grey(&grey, width, height, format)?;
    }
    Ok(grey)
}

/// A Bayer mosaic (8 bits) to grey, by OpenCV's demosaicing. OpenCV names a pattern by the
/// second row's second and third pixels, GenICam by the first row's first two: GenICam's
/// BayerRG is OpenCV's BayerBG, and so on.
fn bayer_to_grey(mosaic: &[u8], width: u32, height: u32, format: &str) -> Result<Vec<u8>, String> {
    use opencv::core::{Mat, CV_8UC1};
    use opencv::imgproc;
    use opencv::prelude::*;
    let code = match format {
        "BayerRG8" => imgproc::COLOR_BayerBG2GRAY,
        "BayerGR8" => imgproc::COLOR_BayerGB2GRAY,
        "BayerGB8" => imgproc::COLOR_BayerGR2GRAY,
        "BayerBG8" => imgproc::COLOR_BayerRG2GRAY,
        other => return Err(format!("{other} is not a Bayer format")),
    };
    let src =
        Mat::new_rows_cols_with_data(height as i32, width as i32, mosaic).map_err(|e| e.message)?;
    debug_assert_eq!(src.typ(), CV_8UC1);
    let mut out = Mat::default();
    imgproc::cvt_color(&src, &mut out, code, 0).map_err(|e| e.message)?;
    Ok(out.data_bytes().map_err(|e| e.message)?.to_vec())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn deep_pixels_scale_to_eight_bits_by_their_depth_and_padding_is_skipped() {
        // Two lines of two Mono12 pixels, 3 bytes of padding after each line.
        let le = |v: u16| v.to_le_bytes();
        let data: Vec<u8> = [&le(0)[..], &le(4095), &[9, 9, 9], &le(2048), &le(100)].concat();
        let grey = to_grey(&data, 2, 2, 3, "Mono12").unwrap();
        assert_eq!(grey, vec![0, 255, 128, 6]);
        let e = to_grey(&data[..6], 2, 2, 3, "Mono12").unwrap_err();
        assert!(e.contains("needs"), "{e}");
        assert_eq!(
            to_grey(&[7, 8, 9, 10], 2, 2, 0, "Mono8").unwrap(),
            vec![7, 8, 9, 10]
        );
    }

    #[test]
    fn a_uniform_mosaic_is_a_uniform_grey() {
        // Every colour site at the same level: grey everywhere, whatever the pattern.
        for format in ["BayerRG8", "BayerGR8", "BayerGB8", "BayerBG8"] {
            let grey = to_grey(&[120; 64], 8, 8, 0, format).unwrap();
            assert!(
                grey.iter().all(|&g| g.abs_diff(120) <= 1),
                "{format}: {grey:?}"
            );
        }
    }

    #[test]
    fn frame_ids_count_across_the_sixteen_bit_wrap() {
        assert_eq!(frame_id_step(10, 11), 1);
        assert_eq!(frame_id_step(10, 13), 3);
        assert_eq!(frame_id_step(65534, 1), 2);
        assert_eq!(frame_id_step(65535, 1), 1);
        assert_eq!(frame_id_step(500, 3), 1);
        assert_eq!(frame_id_step(7, 7), 1);
    }
}
