//! The local background a dark object is measured against, and the dark-pixel mask.
//!
//! - In a region of interest: a plane fitted by least squares to the ROI's border pixels, with
//!   one robust pass that drops border pixels far darker or brighter than the first fit (a bead
//!   cut by the border). The plane follows an illumination gradient across the ROI; vignetting
//!   is far smaller than the noise over an ROI and is ignored.
//! - Over a whole frame: the frame at half resolution (2 x 2 area average, which also halves
//!   the noise), reduced again 4 x, closed with a square larger than the largest bead (a grey
//!   closing removes dark objects narrower than the kernel and keeps the bright background),
//!   and interpolated back to half resolution. This follows gradients and vignetting alike.
//!
//! A pixel is dark when it is darker than its background by more than a fraction of it
//! (`tracker.threshold_depth_fraction`), which makes the threshold independent of the
//! illumination level (the thesis's mean-minus-std threshold moves with the ROI's content).
//!
//! Pure apart from OpenCV calls; imports nothing from tokio, axum, serialport or wgpu.

use opencv::core::{Mat, Point, Size, BORDER_REPLICATE};
use opencv::imgproc;
use opencv::prelude::*;

use super::blob_finder::MaskPlacement;
use super::frame_mat::{cv, frame_mat, mat_bytes, PixelRect};
use super::VisionError;
use crate::frame::Frame;

/// A background plane over a rectangle: level at pixel centre (u + 0.5, v + 0.5) (full-frame
/// pixel indices u, v) is `level_dn + slope_u * (u + 0.5 - ref_u) + slope_v * (v + 0.5 - ref_v)`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Plane {
    pub level_dn: f64,
    pub slope_u_dn_per_px: f64,
    pub slope_v_dn_per_px: f64,
    pub ref_u_px: f64,
    pub ref_v_px: f64,
    /// Robust standard deviation of the border pixels about the plane [DN].
    pub noise_dn: f64,
}

impl Plane {
    pub fn at(&self, u_px: f64, v_px: f64) -> f64 {
        self.level_dn
            + self.slope_u_dn_per_px * (u_px - self.ref_u_px)
            + self.slope_v_dn_per_px * (v_px - self.ref_v_px)
    }
}

/// Fit the background plane to the border ring (2 px wide) of `rect` in a `width`-wide frame.
/// `None` when the rectangle is too small or the fit is degenerate.
pub fn border_plane(data: &[u8], width: usize, rect: PixelRect) -> Option<Plane> {
    let (x0, y0, w, h) = (
        rect.x0 as usize,
        rect.y0 as usize,
        rect.w as usize,
        rect.h as usize,
    );
    if w < 6 || h < 6 || (y0 + h - 1) * width + x0 + w > data.len() {
        return None;
    }
    let ref_u = x0 as f64 + w as f64 * 0.5;
    let ref_v = y0 as f64 + h as f64 * 0.5;
    // The two outermost rows and columns: whole rows at the top and bottom, two pixels at
    // each end of the rows between.
    let mut samples: Vec<(f64, f64, f64)> = Vec::with_capacity(4 * (w + h));
    let mut push = |u: usize, v: usize| {
        samples.push((
            u as f64 + 0.5 - ref_u,
            v as f64 + 0.5 - ref_v,
            data[v * width + u] as f64,
        ));
    };
    for v in y0..y0 + h {
        if v < y0 + 2 || v >= y0 + h - 2 {
            (x0..x0 + w).for_each(|u| push(u, v));
        } else {
            [x0, x0 + 1, x0 + w - 2, x0 + w - 1]
                .into_iter()
                .for_each(|u| push(u, v));
        }
    }
    let first = fit_plane(samples.iter().copied())?;
    let mut residuals: Vec<f64> = samples
        .iter()
        .map(|&(a, b, z)| z - first.0 - first.1 * a - first.2 * b)
        .collect();
    let noise = robust_sigma(&mut residuals);
    let keep = |&(a, b, z): &(f64, f64, f64)| {
        let r = z - first.0 - first.1 * a - first.2 * b;
        r > -3.0 * noise - 2.0 && r < 4.0 * noise + 2.0
    };
    let (level, su, sv) = fit_plane(samples.iter().copied().filter(keep)).unwrap_or(first);
    Some(Plane {
        level_dn: level,
        slope_u_dn_per_px: su,
        slope_v_dn_per_px: sv,
        ref_u_px: ref_u,
        ref_v_px: ref_v,
        noise_dn: noise,
    })
}

/// Least squares z = a + b x + c y over centred coordinates.
fn fit_plane(samples: impl Iterator<Item = (f64, f64, f64)>) -> Option<(f64, f64, f64)> {
    let (mut n, mut sx, mut sy, mut sxx, mut sxy, mut syy) = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
    let (mut sz, mut sxz, mut syz) = (0.0, 0.0, 0.0);
    for (x, y, z) in samples {
        n += 1.0;
        sx += x;
        sy += y;
        sxx += x * x;
        sxy += x * y;
        syy += y * y;
        sz += z;
        sxz += x * z;
        syz += y * z;
    }
    if n < 6.0 {
        return None;
    }
    let m = nalgebra::Matrix3::new(n, sx, sy, sx, sxx, sxy, sy, sxy, syy);
    let sol = m.cholesky()?.solve(&nalgebra::Vector3::new(sz, sxz, syz));
    sol.iter()
        .all(|v| v.is_finite())
        .then_some((sol[0], sol[1], sol[2]))
}

/// 1.4826 x the median absolute deviation (the residuals are centred already). Reorders.
fn robust_sigma(residuals: &mut [f64]) -> f64 {
    if residuals.is_empty() {
        return 0.0;
    }
    for r in residuals.iter_mut() {
        *r = r.abs();
    }
    let mid = residuals.len() / 2;
    let (_, median, _) = residuals.select_nth_unstable_by(mid, |a, b| a.total_cmp(b));
    1.4826 * *median
}

/// The whole-frame background at half resolution, with the half-resolution frame itself.
#[derive(Default)]
pub struct FrameBackground {
    half: Mat,
    small: Mat,
    closed: Mat,
    background: Mat,
    /// Half-resolution frame, row-major.
    pub half_data: Vec<u8>,
    /// Background at half resolution, row-major.
    pub background_data: Vec<u8>,
    pub half_width: usize,
    pub half_height: usize,
}

impl FrameBackground {
    /// Compute both images for `frame`. `max_diameter_px` is the largest dark object to
    /// remove from the background (full-resolution pixels).
    pub fn compute(&mut self, frame: &Frame, max_diameter_px: f64) -> Result<(), VisionError> {
        let mat = frame_mat(frame)?;
        let (w, h) = (mat.cols(), mat.rows());
        let (hw, hh) = ((w / 2).max(1), (h / 2).max(1));
        imgproc::resize(
            &mat,
            &mut self.half,
            Size::new(hw, hh),
            0.0,
            0.0,
            imgproc::INTER_AREA,
        )
        .map_err(cv("halving the frame"))?;
        let (sw, sh) = ((hw / 4).max(1), (hh / 4).max(1));
        imgproc::resize(
            &self.half,
            &mut self.small,
            Size::new(sw, sh),
            0.0,
            0.0,
            imgproc::INTER_AREA,
        )
        .map_err(cv("reducing the frame"))?;
        // Kernel wider than the largest bead at 1/8 scale, with room for the blurred edge.
        let k = (((max_diameter_px / 8.0).ceil() as i32 + 2) | 1).clamp(3, 63);
        let kernel = imgproc::get_structuring_element(
            imgproc::MORPH_RECT,
            Size::new(k, k),
            Point::new(-1, -1),
        )
        .map_err(cv("building the closing kernel"))?;
        let border = imgproc::morphology_default_border_value().map_err(cv("border value"))?;
        imgproc::morphology_ex(
            &self.small,
            &mut self.closed,
            imgproc::MORPH_CLOSE,
            &kernel,
            Point::new(-1, -1),
            1,
            BORDER_REPLICATE,
            border,
        )
        .map_err(cv("closing the background"))?;
        imgproc::resize(
            &self.closed,
            &mut self.background,
            Size::new(hw, hh),
            0.0,
            0.0,
            imgproc::INTER_LINEAR,
        )
        .map_err(cv("enlarging the background"))?;
        mat_bytes(&self.half, &mut self.half_data)?;
        mat_bytes(&self.background, &mut self.background_data)?;
        self.half_width = hw as usize;
        self.half_height = hh as usize;
        Ok(())
    }

    /// Dark-pixel mask (255 = dark) at half resolution.
    pub fn dark_mask(&self, depth_fraction: f64, mask: &mut Vec<u8>) {
        let keep = (1.0 - depth_fraction) as f32;
        mask.clear();
        mask.extend(
            self.half_data
                .iter()
                .zip(&self.background_data)
                .map(|(&i, &b)| {
                    if (i as f32) < b as f32 * keep {
                        255u8
                    } else {
                        0
                    }
                }),
        );
    }
}

/// Dark-pixel mask of a ROI (255 = dark): `smoothed` holds the ROI's pixels (row-major,
/// `w` x `h`, placed in the frame by `placement`: a reduced copy has a scale above 1), the
/// plane is the ROI's background in full-resolution pixels.
pub fn roi_dark_mask(
    smoothed: &[u8],
    (w, h): (usize, usize),
    placement: MaskPlacement,
    plane: &Plane,
    depth_fraction: f64,
    mask: &mut Vec<u8>,
) {
    let keep = (1.0 - depth_fraction) as f32;
    let MaskPlacement { scale, offset_px } = placement;
    mask.clear();
    mask.resize(w * h, 0);
    for (row, (values, out)) in smoothed
        .chunks(w.max(1))
        .zip(mask.chunks_mut(w.max(1)))
        .enumerate()
    {
        // The threshold along the row is linear in u: start (at the first pixel's centre)
        // and step.
        let start = plane.at(
            offset_px.x + 0.5 * scale.x,
            offset_px.y + (row as f64 + 0.5) * scale.y,
        ) as f32
            * keep;
        let step = (plane.slope_u_dn_per_px * scale.x) as f32 * keep;
        // Branch-free, so the compiler vectorises the row.
        for (u, (&value, m)) in values.iter().zip(out.iter_mut()).enumerate() {
            *m = if (value as f32) < start + step * u as f32 {
                255
            } else {
                0
            };
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn border_plane_follows_a_gradient_and_ignores_a_dark_corner() {
        let (w, h) = (64usize, 48usize);
        let mut data = vec![0u8; w * h];
        for v in 0..h {
            for u in 0..w {
                let level = 150.0 + 0.5 * (u as f64 + 0.5) - 0.25 * (v as f64 + 0.5);
                data[v * w + u] = level.round() as u8;
            }
        }
        // A dark object cut by the border.
        for v in 0..6 {
            for u in 0..6 {
                data[v * w + u] = 40;
            }
        }
        let rect = PixelRect {
            x0: 0,
            y0: 0,
            w: w as u32,
            h: h as u32,
        };
        let plane = border_plane(&data, w, rect).unwrap();
        assert!((plane.slope_u_dn_per_px - 0.5).abs() < 0.02, "{plane:?}");
        assert!((plane.slope_v_dn_per_px + 0.25).abs() < 0.02, "{plane:?}");
        assert!(
            (plane.at(32.0, 24.0) - (150.0 + 16.0 - 6.0)).abs() < 0.5,
            "{plane:?}"
        );
    }
}
