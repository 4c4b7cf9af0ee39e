//! Frames to and from image files, through OpenCV's codecs.

use opencv::core::{Mat, Vector};
use opencv::imgcodecs;
use opencv::prelude::*;

use crate::frame::Frame;

#[derive(Debug, thiserror::Error)]
pub enum ImageFileError {
    #[error("{path}: {message}")]
    Codec { path: String, message: String },
}

fn codec(path: &str, message: impl std::fmt::Display) -> ImageFileError {
    ImageFileError::Codec {
        path: path.to_string(),
        message: message.to_string(),
    }
}

/// Write `frame` as an 8-bit grey image; the format follows the extension (`.png`, `.jpg`...).
pub fn write_image(path: &str, frame: &Frame) -> Result<(), ImageFileError> {
    let mat = Mat::new_rows_cols_with_data(frame.height as i32, frame.width as i32, &frame.data)
        .map_err(|e| codec(path, e))?;
    match imgcodecs::imwrite(path, &mat, &Vector::new()) {
        Ok(true) => Ok(()),
        Ok(false) => Err(codec(
            path,
            "OpenCV could not write this file (check the extension and folder)",
        )),
        Err(e) => Err(codec(path, e)),
    }
}

/// Read an image file as an 8-bit grey frame (colour images are converted).
pub fn read_image(path: &str) -> Result<Frame, ImageFileError> {
    if !std::path::Path::new(path).is_file() {
        return Err(codec(path, "no such file"));
    }
    let mat = imgcodecs::imread(path, imgcodecs::IMREAD_GRAYSCALE).map_err(|e| codec(path, e))?;
    if mat.empty() {
        return Err(codec(path, "not a readable image"));
    }
    let (width, height) = (mat.cols() as u32, mat.rows() as u32);
    let data = if mat.is_continuous() {
        mat.data_bytes().map_err(|e| codec(path, e))?.to_vec()
    } else {
        let mut data = Vec::with_capacity((width * height) as usize);
        for r in 0..mat.rows() {
            let row = mat.row(r).map_err(|e| codec(path, e))?;
            let row = row.try_clone().map_err(|e| codec(path, e))?;
            data.extend_from_slice(row.data_bytes().map_err(|e| codec(path, e))?);
        }
        data
    };
    Ok(Frame {
        width,
        height,
        data,
        seq: 0,
        timestamp_s: 0.0,
    })
}

/// Encode `frame` as JPEG at `quality` (1-100).
pub fn encode_jpeg(frame: &Frame, quality: u32) -> Result<Vec<u8>, ImageFileError> {
    encode_jpeg_scaled(frame, quality, 1)
}

/// Encode `frame` shrunk by the integer factor `divisor` (1 = full size) as JPEG. The shrink
/// averages each `divisor` x `divisor` block (OpenCV's area interpolation), so a half-size
/// viewer stream shows the bead as the full image does, only coarser.
pub fn encode_jpeg_scaled(
    frame: &Frame,
    quality: u32,
    divisor: u32,
) -> Result<Vec<u8>, ImageFileError> {
    let full = Mat::new_rows_cols_with_data(frame.height as i32, frame.width as i32, &frame.data)
        .map_err(|e| codec("<jpeg>", e))?;
    if divisor <= 1 {
        return encode_mat(&full, quality);
    }
    let size = opencv::core::Size::new(
        (frame.width / divisor).max(1) as i32,
        (frame.height / divisor).max(1) as i32,
    );
    let mut small = Mat::default();
    opencv::imgproc::resize(
        &full,
        &mut small,
        size,
        0.0,
        0.0,
        opencv::imgproc::INTER_AREA,
    )
    .map_err(|e| codec("<jpeg>", e))?;
    encode_mat(&small, quality)
}

fn encode_mat(
    mat: &impl opencv::core::ToInputArray,
    quality: u32,
) -> Result<Vec<u8>, ImageFileError> {
    let mut buf = Vector::<u8>::new();
    let params = Vector::<i32>::from_slice(&[
        imgcodecs::IMWRITE_JPEG_QUALITY,
        quality.clamp(1, 100) as i32,
    ]);
    match imgcodecs::imencode(".jpg", mat, &mut buf, &params) {
        Ok(true) => Ok(buf.to_vec()),
        Ok(false) => Err(codec("<jpeg>", "OpenCV could not encode the frame")),
        Err(e) => Err(codec("<jpeg>", e)),
    }
}
