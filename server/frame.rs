//! Camera frames: 8-bit grey images with their sequence number and timestamp.
//!
//! Pixel (column u, row v) covers [u, u+1) x [v, v+1) in the pixel frame of [`crate::geometry`].
//! Pure.

/// One grey camera frame, row-major, one byte per pixel.
#[derive(Clone, Debug, PartialEq)]
pub struct Frame {
    pub width: u32,
    pub height: u32,
    /// `width * height` bytes, row 0 first.
    pub data: Vec<u8>,
    /// Counts frames delivered by the source, from 0.
    pub seq: u64,
    /// Time the frame was exposed, on the rig's clock [s].
    pub timestamp_s: f64,
}

impl Frame {
    /// A frame of one grey level.
    pub fn filled(width: u32, height: u32, value: u8) -> Frame {
        Frame {
            width,
            height,
            data: vec![value; width as usize * height as usize],
            seq: 0,
            timestamp_s: 0.0,
        }
    }

    /// The pixel in column `u`, row `v`. Panics outside the frame (callers index within bounds).
    pub fn at(&self, u: u32, v: u32) -> u8 {
        self.data[v as usize * self.width as usize + u as usize]
    }

    /// Mean grey level over the whole frame.
    pub fn mean(&self) -> f64 {
        self.data.iter().map(|&v| v as u64).sum::<u64>() as f64 / self.data.len().max(1) as f64
    }
}
