//! `[genicam]`: a GenICam camera (GigE Vision, USB3 Vision) through Aravis, used when
//! `hardware.camera = "genicam"` (`server/rig/genicam_camera.rs`).
//!
//! Every setting is written to the camera when it opens and read back; a value the camera does
//! not accept (outside its range, a pixel format it lacks) is refused by name, never clipped.

use serde::{Deserialize, Serialize};

use crate::params::{ParamError, ParamResult};

/// The pixel formats frames are converted from (to the tracker's 8-bit grey): monochrome at 8
/// to 16 bits (the 10-16 bit ones in 16-bit little-endian containers, scaled to 8 bits by their
/// depth) and the four 8-bit Bayer mosaics (converted to grey by OpenCV). GenICam's names.
pub const PIXEL_FORMATS: [&str; 9] = [
    "Mono8", "Mono10", "Mono12", "Mono14", "Mono16", "BayerRG8", "BayerGR8", "BayerGB8", "BayerBG8",
];

/// A GenICam camera's settings.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct GenicamConfig {
    /// Which camera: "" (default) the first one Aravis finds; else its Aravis device id as
    /// `microsteer doctor` lists it (vendor-model-serial, e.g. "Aravis-Fake-GV01"), its serial
    /// number, or a GigE Vision camera's IP address (e.g. "192.168.10.20").
    pub device_id: String,
    /// Pixel format, one of [`PIXEL_FORMATS`]. Default "Mono8".
    pub pixel_format: String,
    /// Exposure time [us]; automatic exposure is switched off. Default 10000. Tell the
    /// estimator too (`estimator.exposure_s`) so it measures a moving bead's smear right.
    pub exposure_us: f64,
    /// Analog gain [dB]; automatic gain is switched off. Default 0.
    pub gain_db: f64,
    /// Region of interest on the sensor [px]: `[x, y, width, height]`, width and height equal to
    /// `camera.width_px` and `camera.height_px`; `[]` (default) is the whole sensor, which must
    /// then be that size.
    pub roi: Vec<u32>,
    /// Frames per second the camera delivers [Hz]; it paces the loop. 0 (default) =
    /// `loop.rate_hz`.
    pub frame_rate_hz: f64,
}

impl Default for GenicamConfig {
    fn default() -> Self {
        GenicamConfig {
            device_id: String::new(),
            pixel_format: "Mono8".to_string(),
            exposure_us: 10_000.0,
            gain_db: 0.0,
            roi: Vec::new(),
            frame_rate_hz: 0.0,
        }
    }
}

/// A region of interest on the sensor [px].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Roi {
    pub x: u32,
    pub y: u32,
    pub width: u32,
    pub height: u32,
}

impl GenicamConfig {
    /// The ROI, `None` for the whole sensor (call after [`GenicamConfig::validate`]).
    pub fn roi(&self) -> Option<Roi> {
        match self.roi[..] {
            [x, y, width, height] => Some(Roi {
                x,
                y,
                width,
                height,
            }),
            _ => None,
        }
    }

    /// The frame rate asked of the camera [Hz]: `frame_rate_hz`, or the loop's when it is 0.
    pub fn frame_rate_or(&self, loop_rate_hz: f64) -> f64 {
        if self.frame_rate_hz == 0.0 {
            loop_rate_hz
        } else {
            self.frame_rate_hz
        }
    }

    /// Check every value; errors name the key below `genicam.`. `image_size`: the camera's
    /// image as `[camera]` says it is (`width_px`, `height_px`), which a ROI must match.
    pub fn validate(&self, image_size: (u32, u32)) -> ParamResult {
        let err = |key: &str, message: String| Err(ParamError::new(key, message));
        if !PIXEL_FORMATS.contains(&self.pixel_format.as_str()) {
            return err(
                "pixel_format",
                format!(
                    "must be one of {}, got {:?}",
                    PIXEL_FORMATS.join(", "),
                    self.pixel_format
                ),
            );
        }
        if !(self.exposure_us.is_finite() && self.exposure_us > 0.0 && self.exposure_us <= 1e7) {
            return err(
                "exposure_us",
                format!(
                    "must be more than 0 and at most 1e7 us (10 s), got {}",
                    self.exposure_us
                ),
            );
        }
        if !(self.gain_db.is_finite() && (-20.0..=60.0).contains(&self.gain_db)) {
            return err(
                "gain_db",
                format!("must be between -20 and 60 dB, got {}", self.gain_db),
            );
        }
        if !(self.frame_rate_hz.is_finite() && (0.0..=10_000.0).contains(&self.frame_rate_hz)) {
            return err(
                "frame_rate_hz",
                format!(
                    "must be 0 (= loop.rate_hz) or a rate up to 10000 Hz, got {}",
                    self.frame_rate_hz
                ),
            );
        }
        match self.roi[..] {
            [] => {}
            [_, _, width, height] => {
                if (width, height) != image_size {
                    return err(
                        "roi",
                        format!(
                            "its size {width} x {height} px must equal camera.width_px x camera.height_px ({} x {})",
                            image_size.0, image_size.1
                        ),
                    );
                }
            }
            _ => {
                return err(
                    "roi",
                    format!(
                    "must be [] (the whole sensor) or [x, y, width, height] in px, got {} numbers",
                    self.roi.len()
                ),
                )
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bad_values_are_named() {
        let ok = GenicamConfig::default();
        ok.validate((1024, 768)).unwrap();
        type Change = fn(&mut GenicamConfig);
        let cases: [(Change, &str); 6] = [
            (|c| c.pixel_format = "RGB8".into(), "pixel_format"),
            (|c| c.exposure_us = 0.0, "exposure_us"),
            (|c| c.gain_db = f64::NAN, "gain_db"),
            (|c| c.frame_rate_hz = -1.0, "frame_rate_hz"),
            (|c| c.roi = vec![0, 0, 640], "roi"),
            (|c| c.roi = vec![0, 0, 640, 480], "roi"),
        ];
        for (change, key) in cases {
            let mut c = ok.clone();
            change(&mut c);
            let e = c.validate((1024, 768)).unwrap_err();
            assert_eq!(e.key, key, "{e:?}");
        }
        let mut c = ok.clone();
        c.roi = vec![16, 8, 1024, 768];
        c.validate((1024, 768)).unwrap();
        assert_eq!(
            c.roi(),
            Some(Roi {
                x: 16,
                y: 8,
                width: 1024,
                height: 768
            })
        );
        assert_eq!(ok.frame_rate_or(30.0), 30.0);
    }
}
