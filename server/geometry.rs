//! The two frames everything is measured in, and the map between them.
//!
//! - **Rig frame**: origin at the reservoir centre, x right, y up (as seen in the camera after
//!   calibration), in micrometres at every edge (metres inside `physics`).
//! - **Pixel frame**: origin at the top-left corner of the top-left pixel, u right, v down, so the
//!   centre of pixel (0, 0) is (0.5, 0.5) and the centre of a 1024 x 768 image is (512, 384).
//!
//! Pure.

use nalgebra::{Matrix2, Vector2};
use serde::{Deserialize, Serialize};

/// A point or vector in the rig frame [um].
pub type RigPointUm = Vector2<f64>;
/// A point in the pixel frame [px].
pub type PixelPoint = Vector2<f64>;

/// Similarity transform between the rig frame and the pixel frame.
///
/// `u = u0 + ( cos t * x - sin t * y) / s`, `v = v0 - (sin t * x + cos t * y) / s`, with
/// `(u0, v0)` = [`origin_px`](Self::origin_px), `t` = [`rotation_rad`](Self::rotation_rad)
/// (counter-clockwise as displayed) and `s` = [`um_per_px`](Self::um_per_px).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct PixelTransform {
    /// Where the rig origin appears in the image [px].
    pub origin_px: [f64; 2],
    /// Rotation of the rig axes in the image, counter-clockwise as displayed [rad].
    pub rotation_rad: f64,
    /// Scale [um per px].
    pub um_per_px: f64,
}

impl PixelTransform {
    /// Rig origin at the image centre, no rotation.
    pub fn centred(width_px: u32, height_px: u32, um_per_px: f64) -> Self {
        PixelTransform {
            origin_px: [width_px as f64 * 0.5, height_px as f64 * 0.5],
            rotation_rad: 0.0,
            um_per_px,
        }
    }

    /// Linear part: pixel offset = M * rig offset.
    fn matrix(&self) -> Matrix2<f64> {
        let (s, c) = self.rotation_rad.sin_cos();
        Matrix2::new(c, -s, -s, -c) / self.um_per_px
    }

    pub fn rig_to_px(&self, p_um: RigPointUm) -> PixelPoint {
        Vector2::from(self.origin_px) + self.matrix() * p_um
    }

    pub fn px_to_rig(&self, q_px: PixelPoint) -> RigPointUm {
        // M is a scaled reflection-rotation: M^-1 = s^2 M^T.
        let d = q_px - Vector2::from(self.origin_px);
        self.matrix().transpose() * d * (self.um_per_px * self.um_per_px)
    }

    /// Rig-frame rectangle the image covers: (min corner, max corner) [um] of the axis-aligned box
    /// around the image's four corners.
    pub fn field_of_view_um(&self, width_px: u32, height_px: u32) -> (RigPointUm, RigPointUm) {
        let corners = [
            (0.0, 0.0),
            (width_px as f64, 0.0),
            (0.0, height_px as f64),
            (width_px as f64, height_px as f64),
        ];
        let mut lo = Vector2::repeat(f64::INFINITY);
        let mut hi = Vector2::repeat(f64::NEG_INFINITY);
        for (u, v) in corners {
            let p = self.px_to_rig(Vector2::new(u, v));
            lo = lo.inf(&p);
            hi = hi.sup(&p);
        }
        (lo, hi)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_axes() {
        let t = PixelTransform {
            origin_px: [519.3, 379.9],
            rotation_rad: 0.0,
            um_per_px: 2.0,
        };
        // +x in the rig is right in the image, +y is up (smaller v).
        let q = t.rig_to_px(Vector2::new(20.0, 10.0));
        assert!((q - Vector2::new(529.3, 374.9)).norm() < 1e-12);
        let r = PixelTransform {
            rotation_rad: 0.3,
            ..t
        };
        let p = Vector2::new(-123.4, 56.7);
        assert!((r.px_to_rig(r.rig_to_px(p)) - p).norm() < 1e-9);
    }

    #[test]
    fn positive_rotation_is_counter_clockwise_on_screen() {
        let t = PixelTransform {
            origin_px: [0.0, 0.0],
            rotation_rad: std::f64::consts::FRAC_PI_2,
            um_per_px: 1.0,
        };
        // The rig x axis, turned a quarter counter-clockwise on screen, points up (v < 0).
        let q = t.rig_to_px(Vector2::new(1.0, 0.0));
        assert!(q.x.abs() < 1e-12 && (q.y + 1.0).abs() < 1e-12);
    }
}
