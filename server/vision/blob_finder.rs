//! Dark blobs from a dark-pixel mask: connected components, holes filled, touching beads split.
//!
//! 1. Connected components (8-connected, OpenCV) of the mask.
//! 2. Each component's holes are filled (a flood fill of the outside within its bounding box):
//!    a bead whose bright lensing centre is above the threshold is a ring in the mask, and
//!    becomes a disc again.
//! 3. The filled blob's area and moment circularity `A^2 / (2 pi (mu20 + mu02))` (1 for a disc,
//!    2/3 for two touching equal discs) decide what it is: a single bead when its area fits
//!    the size limits and it is round; several touching beads when it is larger or elongated;
//!    otherwise debris or noise, refused.
//! 4. Touching beads are split at the maxima of the blob's Euclidean distance transform: each
//!    bead's centre is a maximum whose value is about its radius, and the neck between two
//!    beads is a saddle. Maxima closer together than the larger of their values belong to one
//!    bead.
//!
//! The thesis's tracker has no step 1 (it takes the moments of everything in the ROI, its
//! stated limitation, Part I II-D).
//!
//! Pure apart from OpenCV calls; imports nothing from tokio, axum, serialport or wgpu.

use nalgebra::Vector2;
use opencv::core::{Mat, CV_32F, CV_32S};
use opencv::imgproc;
use opencv::prelude::*;

use super::frame_mat::cv;
use super::VisionError;

/// Size limits of a single bead, in full-resolution pixels.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BlobLimits {
    pub min_radius_px: f64,
    pub max_radius_px: f64,
}

/// Where a mask lies in the full-resolution frame: mask pixel (i, j) covers full-resolution
/// pixels from `offset_px + (i, j) * scale` to `offset_px + (i + 1, j + 1) * scale`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MaskPlacement {
    pub scale: Vector2<f64>,
    pub offset_px: Vector2<f64>,
}

/// A candidate bead.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Blob {
    /// Centre estimate, pixel frame of the full-resolution frame [px].
    pub centre_px: Vector2<f64>,
    /// Radius estimate [px].
    pub radius_px: f64,
    /// Filled area [full-resolution px]; for a split bead, pi r^2 of its share.
    pub area_px: f64,
    /// Moment circularity of the filled blob (1 = disc).
    pub circularity: f64,
    /// The blob touches the mask's edge (it may be cut off).
    pub touches_edge: bool,
    /// This bead was split from a blob of touching beads.
    pub split: bool,
}

/// Circularity below which a blob is taken to be several beads.
const ROUND: f64 = 0.85;

/// Connected components and the scratch space to analyse them; reuse it between frames.
#[derive(Default)]
pub struct BlobFinder {
    labels: Mat,
    stats: Mat,
    centroids: Mat,
    local: Vec<u8>,
    stack: Vec<usize>,
    distance: Mat,
}

impl BlobFinder {
    /// Find the blobs of `mask` (`w` x `h`, 255 = dark, placed in the frame by `placement`).
    /// Blobs are appended to `out`.
    pub fn find(
        &mut self,
        mask: &[u8],
        (w, h): (usize, usize),
        placement: MaskPlacement,
        limits: &BlobLimits,
        out: &mut Vec<Blob>,
    ) -> Result<(), VisionError> {
        let MaskPlacement { scale, offset_px } = placement;
        if w == 0 || h == 0 || mask.len() != w * h {
            return Err(VisionError::BadFrame {
                width: w as u32,
                height: h as u32,
                len: mask.len(),
            });
        }
        let mat = Mat::new_rows_cols_with_data(h as i32, w as i32, mask)
            .map_err(cv("wrapping the mask"))?;
        let n = imgproc::connected_components_with_stats(
            &mat,
            &mut self.labels,
            &mut self.stats,
            &mut self.centroids,
            8,
            CV_32S,
        )
        .map_err(cv("connected components"))?;
        let mean_scale = (scale.x * scale.y).sqrt();
        let min_r = limits.min_radius_px / mean_scale;
        let max_r = limits.max_radius_px / mean_scale;
        let min_area = std::f64::consts::PI * min_r * min_r;
        let max_area = std::f64::consts::PI * max_r * max_r;
        for label in 1..n {
            let stat = |k: i32| -> Result<i32, VisionError> {
                self.stats
                    .at_2d::<i32>(label, k)
                    .copied()
                    .map_err(cv("component statistics"))
            };
            let (left, top) = (stat(imgproc::CC_STAT_LEFT)?, stat(imgproc::CC_STAT_TOP)?);
            let (bw, bh) = (
                stat(imgproc::CC_STAT_WIDTH)?,
                stat(imgproc::CC_STAT_HEIGHT)?,
            );
            let raw_area = stat(imgproc::CC_STAT_AREA)? as f64;
            // Quick refusals: too small even as a ring, or a bounding box too small for a bead.
            if raw_area < 0.25 * min_area || (bw.max(bh) as f64) < 1.5 * min_r {
                continue;
            }
            let shape = self.filled_shape(
                label,
                left as usize,
                top as usize,
                bw as usize,
                bh as usize,
                w,
            )?;
            let touches_edge =
                left == 0 || top == 0 || (left + bw) as usize >= w || (top + bh) as usize >= h;
            let to_full = |x: f64, y: f64| offset_px + Vector2::new(x * scale.x, y * scale.y);
            if shape.area >= min_area && shape.area <= max_area && shape.circularity >= ROUND {
                out.push(Blob {
                    centre_px: to_full(shape.cx, shape.cy),
                    radius_px: (shape.area / std::f64::consts::PI).sqrt() * mean_scale,
                    area_px: shape.area * scale.x * scale.y,
                    circularity: shape.circularity,
                    touches_edge,
                    split: false,
                });
            } else if shape.area >= 1.5 * min_area
                && (shape.circularity < ROUND || shape.area > max_area)
                && shape.area <= 12.0 * max_area
            {
                for (x, y, r) in self.split(bw as usize, bh as usize, min_r)? {
                    if r > max_r * 1.2 {
                        continue;
                    }
                    out.push(Blob {
                        centre_px: to_full(left as f64 + x, top as f64 + y),
                        radius_px: r * mean_scale,
                        area_px: std::f64::consts::PI * r * r * scale.x * scale.y,
                        circularity: shape.circularity,
                        touches_edge,
                        split: true,
                    });
                }
            }
        }
        Ok(())
    }

    /// Fill the component's holes in a padded local copy (`self.local`: 1 = filled, 0 = outside)
    /// and measure it (mask-pixel coordinates, pixel centres at +0.5).
    fn filled_shape(
        &mut self,
        label: i32,
        left: usize,
        top: usize,
        bw: usize,
        bh: usize,
        w: usize,
    ) -> Result<Shape, VisionError> {
        let (lw, lh) = (bw + 2, bh + 2);
        self.local.clear();
        self.local.resize(lw * lh, 0);
        let labels: &[i32] = self
            .labels
            .data_typed::<i32>()
            .map_err(cv("reading labels"))?;
        for y in 0..bh {
            let row = &labels[(top + y) * w + left..(top + y) * w + left + bw];
            for (x, &l) in row.iter().enumerate() {
                if l == label {
                    self.local[(y + 1) * lw + x + 1] = 1;
                }
            }
        }
        // Flood the outside (value 2) from the padding, 4-connected.
        self.stack.clear();
        self.stack.push(0);
        self.local[0] = 2;
        while let Some(i) = self.stack.pop() {
            let (x, y) = (i % lw, i / lw);
            let visit = |j: usize, local: &mut Vec<u8>, stack: &mut Vec<usize>| {
                if local[j] == 0 {
                    local[j] = 2;
                    stack.push(j);
                }
            };
            if x > 0 {
                visit(i - 1, &mut self.local, &mut self.stack);
            }
            if x + 1 < lw {
                visit(i + 1, &mut self.local, &mut self.stack);
            }
            if y > 0 {
                visit(i - lw, &mut self.local, &mut self.stack);
            }
            if y + 1 < lh {
                visit(i + lw, &mut self.local, &mut self.stack);
            }
        }
        let (mut n, mut sx, mut sy, mut sxx, mut syy) = (0.0, 0.0, 0.0, 0.0, 0.0);
        for (i, cell) in self.local.iter_mut().enumerate() {
            // 1 = filled (component or hole), 0 = outside, for the distance transform.
            *cell = if *cell == 2 { 0 } else { 1 };
            if *cell == 1 {
                let x = (i % lw) as f64 - 1.0 + 0.5;
                let y = (i / lw) as f64 - 1.0 + 0.5;
                n += 1.0;
                sx += x;
                sy += y;
                sxx += x * x;
                syy += y * y;
            }
        }
        let (cx, cy) = (sx / n, sy / n);
        let mu = (sxx / n - cx * cx) + (syy / n - cy * cy);
        // For a disc of area A: mu20 + mu02 = A^2 / (2 pi) (sums), i.e. A / (2 pi) per pixel.
        let circularity = if mu > 0.0 {
            (n / (2.0 * std::f64::consts::PI * mu)).min(1.0)
        } else {
            0.0
        };
        Ok(Shape {
            area: n,
            cx: cx + left as f64,
            cy: cy + top as f64,
            circularity,
        })
    }

    /// Centres (local coordinates relative to the component's box, pixel centres) and radii of
    /// the beads in the filled blob in `self.local`.
    fn split(
        &mut self,
        bw: usize,
        bh: usize,
        min_r: f64,
    ) -> Result<Vec<(f64, f64, f64)>, VisionError> {
        let (lw, lh) = (bw + 2, bh + 2);
        for cell in self.local.iter_mut() {
            *cell = if *cell == 1 { 255 } else { 0 };
        }
        let src = Mat::new_rows_cols_with_data(lh as i32, lw as i32, &self.local)
            .map_err(cv("wrapping the blob"))?;
        imgproc::distance_transform(
            &src,
            &mut self.distance,
            imgproc::DIST_L2,
            imgproc::DIST_MASK_PRECISE,
            CV_32F,
        )
        .map_err(cv("distance transform"))?;
        let d: &[f32] = self
            .distance
            .data_typed::<f32>()
            .map_err(cv("reading distances"))?;
        let floor = (0.5 * min_r).max(1.5) as f32;
        let mut maxima: Vec<(f32, usize, usize)> = Vec::new();
        for y in 1..lh - 1 {
            for x in 1..lw - 1 {
                let value = d[y * lw + x];
                if value < floor {
                    continue;
                }
                let mut is_max = true;
                'n: for dy in [-1i64, 0, 1] {
                    for dx in [-1i64, 0, 1] {
                        let j = (y as i64 + dy) as usize * lw + (x as i64 + dx) as usize;
                        if d[j] > value {
                            is_max = false;
                            break 'n;
                        }
                    }
                }
                if is_max {
                    maxima.push((value, x, y));
                }
            }
        }
        maxima.sort_by(|a, b| b.0.total_cmp(&a.0));
        let mut accepted: Vec<(f64, f64, f64)> = Vec::new();
        for (value, x, y) in maxima {
            let (px, py, r) = (x as f64 - 1.0 + 0.5, y as f64 - 1.0 + 0.5, value as f64);
            if accepted
                .iter()
                .all(|&(ax, ay, ar)| ((ax - px).powi(2) + (ay - py).powi(2)).sqrt() > ar.max(r))
            {
                accepted.push((px, py, r));
            }
        }
        Ok(accepted)
    }
}

struct Shape {
    area: f64,
    cx: f64,
    cy: f64,
    circularity: f64,
}

#[cfg(test)]
mod tests {
    use super::*;

    fn disc_mask(w: usize, h: usize, discs: &[(f64, f64, f64)], ring_inner: f64) -> Vec<u8> {
        let mut m = vec![0u8; w * h];
        for y in 0..h {
            for x in 0..w {
                for &(cx, cy, r) in discs {
                    let d = ((x as f64 + 0.5 - cx).powi(2) + (y as f64 + 0.5 - cy).powi(2)).sqrt();
                    if d <= r && d >= ring_inner {
                        m[y * w + x] = 255;
                    }
                }
            }
        }
        m
    }

    fn unit(offset_px: Vector2<f64>) -> MaskPlacement {
        MaskPlacement {
            scale: Vector2::new(1.0, 1.0),
            offset_px,
        }
    }

    const LIMITS: BlobLimits = BlobLimits {
        min_radius_px: 8.0,
        max_radius_px: 30.0,
    };

    #[test]
    fn a_ring_is_filled_into_one_round_blob() {
        let mask = disc_mask(80, 80, &[(40.3, 38.7, 20.0)], 7.0);
        let mut out = Vec::new();
        BlobFinder::default()
            .find(&mask, (80, 80), unit(Vector2::zeros()), &LIMITS, &mut out)
            .unwrap();
        assert_eq!(out.len(), 1, "{out:?}");
        assert!(
            (out[0].centre_px - Vector2::new(40.3, 38.7)).norm() < 0.2,
            "{out:?}"
        );
        assert!((out[0].radius_px - 20.0).abs() < 0.5, "{out:?}");
        assert!(out[0].circularity > 0.95);
    }

    #[test]
    fn touching_discs_are_split() {
        let mask = disc_mask(120, 60, &[(35.0, 30.0, 20.0), (75.0, 31.0, 20.0)], 0.0);
        let mut out = Vec::new();
        BlobFinder::default()
            .find(
                &mask,
                (120, 60),
                unit(Vector2::new(100.0, 200.0)),
                &LIMITS,
                &mut out,
            )
            .unwrap();
        assert_eq!(out.len(), 2, "{out:?}");
        let mut xs: Vec<f64> = out.iter().map(|b| b.centre_px.x).collect();
        xs.sort_by(f64::total_cmp);
        assert!(
            (xs[0] - 135.0).abs() < 2.0 && (xs[1] - 175.0).abs() < 2.0,
            "{out:?}"
        );
        assert!(out.iter().all(|b| b.split));
    }

    #[test]
    fn specks_are_refused_and_bad_masks_are_errors() {
        let mut mask = vec![0u8; 50 * 50];
        mask[10 * 50 + 10] = 255;
        let mut out = Vec::new();
        let mut finder = BlobFinder::default();
        finder
            .find(&mask, (50, 50), unit(Vector2::zeros()), &LIMITS, &mut out)
            .unwrap();
        assert!(out.is_empty());
        assert!(finder
            .find(
                &mask[..10],
                (50, 50),
                unit(Vector2::zeros()),
                &LIMITS,
                &mut out
            )
            .is_err());
    }
}
