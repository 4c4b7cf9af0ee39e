//! [`ImageFolderCamera`]: replays recorded frames from a folder of images, in file-name order.
//!
//! Files with an image extension (png, jpg, jpeg, bmp, tif, tiff, pgm, ppm, pnm, webp) are
//! taken, sorted by name as plain text (so name them with leading zeros: `frame_0001.png`).
//! Colour images become grey. Frame `k` gets `seq = k` and `timestamp_s = k / rate`. Errors
//! are typed and immediate: a missing or empty folder is `Disconnected` at open, an unreadable
//! image or one of another size is `Protocol`, and after the last image every call is
//! `Disconnected` with [`ImageFolderCamera::ended`] true.
//!
//! Imports nothing from tokio, axum, serialport or wgpu.

use std::path::{Path, PathBuf};

use super::image_file::read_image;
use super::{Camera, RigError};
use crate::frame::Frame;

const EXTENSIONS: [&str; 10] = [
    "png", "jpg", "jpeg", "bmp", "tif", "tiff", "pgm", "ppm", "pnm", "webp",
];

pub struct ImageFolderCamera {
    device: String,
    files: Vec<PathBuf>,
    next: usize,
    frame_interval_s: f64,
    size: Option<(u32, u32)>,
    ended: bool,
}

impl ImageFolderCamera {
    /// The images in `dir`, timestamped at `frame_rate_hz`.
    pub fn open(dir: &Path, frame_rate_hz: f64) -> Result<ImageFolderCamera, RigError> {
        let device = format!("image folder {}", dir.display());
        let disconnected = |reason: String| RigError::Disconnected {
            device: device.clone(),
            reason,
        };
        if !(frame_rate_hz.is_finite() && frame_rate_hz > 0.0) {
            return Err(disconnected(format!(
                "frame rate must be positive, got {frame_rate_hz} Hz"
            )));
        }
        let entries = std::fs::read_dir(dir).map_err(|e| disconnected(e.to_string()))?;
        let mut files: Vec<PathBuf> = entries
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.is_file())
            .filter(|p| {
                p.extension()
                    .and_then(|e| e.to_str())
                    .is_some_and(|e| EXTENSIONS.contains(&e.to_ascii_lowercase().as_str()))
            })
            .collect();
        files.sort_by(|a, b| a.file_name().cmp(&b.file_name()));
        if files.is_empty() {
            return Err(disconnected(format!(
                "no image files ({})",
                EXTENSIONS.join(", ")
            )));
        }
        Ok(ImageFolderCamera {
            device,
            files,
            next: 0,
            frame_interval_s: 1.0 / frame_rate_hz,
            size: None,
            ended: false,
        })
    }

    /// How many images the folder holds.
    pub fn len(&self) -> usize {
        self.files.len()
    }

    pub fn is_empty(&self) -> bool {
        self.files.is_empty()
    }

    /// Every image has been delivered.
    pub fn ended(&self) -> bool {
        self.ended
    }

    pub fn files(&self) -> &[PathBuf] {
        &self.files
    }
}

impl Camera for ImageFolderCamera {
    fn next_frame(&mut self) -> Result<Frame, RigError> {
        let Some(path) = self.files.get(self.next) else {
            self.ended = true;
            return Err(RigError::Disconnected {
                device: self.device.clone(),
                reason: format!("end of folder: all {} images delivered", self.files.len()),
            });
        };
        let seq = self.next;
        self.next += 1;
        let mut frame = read_image(&path.to_string_lossy()).map_err(|e| RigError::Protocol {
            device: self.device.clone(),
            message: e.to_string(),
        })?;
        match self.size {
            None => self.size = Some((frame.width, frame.height)),
            Some((w, h)) if (w, h) != (frame.width, frame.height) => {
                return Err(RigError::Protocol {
                    device: self.device.clone(),
                    message: format!(
                        "{} is {} x {} px, the folder's first image {w} x {h} px",
                        path.display(),
                        frame.width,
                        frame.height
                    ),
                })
            }
            Some(_) => {}
        }
        frame.seq = seq as u64;
        frame.timestamp_s = seq as f64 * self.frame_interval_s;
        Ok(frame)
    }
}
