//! Frames as OpenCV matrices (borrowed, no copy), integer pixel rectangles, and the mapping of
//! OpenCV errors to [`VisionError`]. Crate-internal.

use opencv::boxed_ref::BoxedRef;
use opencv::core::{Mat, Rect};
use opencv::prelude::*;

use super::VisionError;
use crate::frame::Frame;

/// Smallest frame side the vision code accepts [px].
pub const MIN_FRAME_PX: u32 = 8;

/// Map an OpenCV error to a [`VisionError`] naming the step.
pub fn cv(step: &'static str) -> impl FnOnce(opencv::Error) -> VisionError {
    move |e| VisionError::OpenCv {
        step,
        message: e.message,
    }
}

/// Refuse frames whose data does not match their size, or that are too small to search.
pub fn check_frame(frame: &Frame) -> Result<(), VisionError> {
    let expected = frame.width as usize * frame.height as usize;
    if frame.data.len() != expected
        || frame.width > i32::MAX as u32
        || frame.height > i32::MAX as u32
    {
        return Err(VisionError::BadFrame {
            width: frame.width,
            height: frame.height,
            len: frame.data.len(),
        });
    }
    if frame.width < MIN_FRAME_PX || frame.height < MIN_FRAME_PX {
        return Err(VisionError::FrameTooSmall {
            width: frame.width,
            height: frame.height,
            min_px: MIN_FRAME_PX,
        });
    }
    Ok(())
}

/// The frame as an 8-bit single-channel matrix over its own bytes.
pub fn frame_mat(frame: &Frame) -> Result<BoxedRef<'_, Mat>, VisionError> {
    check_frame(frame)?;
    Mat::new_rows_cols_with_data(frame.height as i32, frame.width as i32, &frame.data)
        .map_err(cv("wrapping the frame"))
}

/// An integer pixel rectangle inside a frame: columns `x0..x0 + w`, rows `y0..y0 + h`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct PixelRect {
    pub x0: u32,
    pub y0: u32,
    pub w: u32,
    pub h: u32,
}

impl PixelRect {
    /// The square of half side `half_px` around `(cx_px, cy_px)`, clipped to the frame; `None`
    /// when nothing of it lies inside or the centre is not finite.
    pub fn around(
        cx_px: f64,
        cy_px: f64,
        half_px: u32,
        width: u32,
        height: u32,
    ) -> Option<PixelRect> {
        if !(cx_px.is_finite() && cy_px.is_finite()) {
            return None;
        }
        let half = half_px as f64;
        let x0 = (cx_px - half).round().max(0.0);
        let y0 = (cy_px - half).round().max(0.0);
        let x1 = (cx_px + half).round().min(width as f64);
        let y1 = (cy_px + half).round().min(height as f64);
        if x1 - x0 < 2.0 || y1 - y0 < 2.0 {
            return None;
        }
        Some(PixelRect {
            x0: x0 as u32,
            y0: y0 as u32,
            w: (x1 - x0) as u32,
            h: (y1 - y0) as u32,
        })
    }

    pub fn cv_rect(&self) -> Rect {
        Rect::new(self.x0 as i32, self.y0 as i32, self.w as i32, self.h as i32)
    }
}

/// Copy a (possibly non-contiguous) 8-bit matrix into a row-major byte vector.
pub fn mat_bytes(mat: &impl MatTraitConst, out: &mut Vec<u8>) -> Result<(), VisionError> {
    out.clear();
    let (rows, cols) = (mat.rows(), mat.cols());
    if mat.is_continuous() {
        out.extend_from_slice(mat.data_bytes().map_err(cv("reading pixels"))?);
        return Ok(());
    }
    out.reserve((rows.max(0) * cols.max(0)) as usize);
    for r in 0..rows {
        let row: &[u8] = mat.at_row::<u8>(r).map_err(cv("reading a row"))?;
        out.extend_from_slice(&row[..cols as usize]);
    }
    Ok(())
}
