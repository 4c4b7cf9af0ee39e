//! The two frames everything is measured in, the map between them, and the one check that a
//! point lies in the reservoir.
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

/// Why a point was refused by [`check_in_reservoir`].
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum PointError {
    /// A coordinate is NaN or infinite; `axis` is `"x_um"` or `"y_um"`.
    #[error("{field}: {axis} is {value}, not a finite number")]
    NotFinite {
        field: String,
        axis: &'static str,
        value: f64,
    },
    /// The point lies outside the square reservoir centred on the rig origin.
    #[error(
        "{field} ({x_um}, {y_um}) um is outside the reservoir (|x|, |y| <= {half_width_um} um)"
    )]
    OutsideReservoir {
        field: String,
        x_um: f64,
        y_um: f64,
        half_width_um: f64,
    },
}

impl PointError {
    /// The coordinate that is wrong, `"x_um"` or `"y_um"`: the one not finite, or outside the
    /// reservoir of side `reservoir_width_um` (`x_um` when both are).
    pub fn axis(&self, reservoir_width_um: f64) -> &'static str {
        match self {
            PointError::NotFinite { axis, .. } => axis,
            PointError::OutsideReservoir { x_um, .. } => {
                if reservoir_axis_um(reservoir_width_um).contains(*x_um) {
                    "y_um"
                } else {
                    "x_um"
                }
            }
        }
    }

    /// What the refused point was (the `field` given to [`check_in_reservoir`]).
    pub fn field(&self) -> &str {
        match self {
            PointError::NotFinite { field, .. } | PointError::OutsideReservoir { field, .. } => {
                field
            }
        }
    }
}

/// The one check that a rig-frame point [um] is finite and inside the square reservoir of side
/// `reservoir_width_um` centred on the origin (`|x|, |y| <= width / 2`; the edge is inside).
/// `field` names the point in the error (e.g. `"target"`, `"point"`).
pub fn check_in_reservoir(
    field: &str,
    x_um: f64,
    y_um: f64,
    reservoir_width_um: f64,
) -> Result<(), PointError> {
    for (axis, value) in [("x_um", x_um), ("y_um", y_um)] {
        if !value.is_finite() {
            return Err(PointError::NotFinite {
                field: field.to_string(),
                axis,
                value,
            });
        }
    }
    let axis = reservoir_axis_um(reservoir_width_um);
    if !(axis.contains(x_um) && axis.contains(y_um)) {
        return Err(PointError::OutsideReservoir {
            field: field.to_string(),
            x_um,
            y_um,
            half_width_um: axis.max,
        });
    }
    Ok(())
}

/// The values one coordinate [um] of a point inside the reservoir may take: `[-width / 2,
/// width / 2]`. [`check_in_reservoir`] checks both with it, and the OpenAPI document states it
/// for every point the API takes.
pub fn reservoir_axis_um(reservoir_width_um: f64) -> crate::params::Range {
    let half_width_um = reservoir_width_um * 0.5;
    crate::params::Range::closed(-half_width_um, half_width_um)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reservoir_check_names_the_point_and_the_bound() {
        assert_eq!(
            check_in_reservoir("target", 5000.0, -5000.0, 10_000.0),
            Ok(())
        );
        let e = check_in_reservoir("target", 5000.5, 0.0, 10_000.0).unwrap_err();
        assert_eq!(
            e.to_string(),
            "target (5000.5, 0) um is outside the reservoir (|x|, |y| <= 5000 um)"
        );
        let e = check_in_reservoir("point", 0.0, f64::NAN, 10_000.0).unwrap_err();
        assert_eq!(e.to_string(), "point: y_um is NaN, not a finite number");
        assert_eq!(e.field(), "point");
    }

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

// ---- settings: the reservoir and the camera image ------------------------------------------

/// Reservoir geometry (rig frame: origin at the reservoir centre, x right, y up).
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct RigConfig {
    /// Side of the square reservoir [um]. Default 10000.
    pub reservoir_width_um: f64,
    /// Depth of the reservoir [um]. Default 5000 (documentation only: beads float at z = 0).
    pub reservoir_depth_um: f64,
}

impl Default for RigConfig {
    fn default() -> Self {
        RigConfig {
            reservoir_width_um: 10_000.0,
            reservoir_depth_um: 5_000.0,
        }
    }
}

/// What the camera is (the same for the real and the simulated rig).
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct CameraConfig {
    /// Frame width [px]. Default 1024.
    pub width_px: u32,
    /// Frame height [px]. Default 768.
    pub height_px: u32,
    /// Nominal scale before calibration [um/px]. Default 2.34.
    pub nominal_um_per_px: f64,
}

impl Default for CameraConfig {
    fn default() -> Self {
        CameraConfig {
            width_px: 1024,
            height_px: 768,
            nominal_um_per_px: 2.34,
        }
    }
}

impl RigConfig {
    pub fn validate(&self) -> crate::params::ParamResult {
        crate::params::positive("reservoir_width_um", self.reservoir_width_um)?;
        crate::params::positive("reservoir_depth_um", self.reservoir_depth_um)
    }

    /// Half the reservoir side [um].
    pub fn half_width_um(&self) -> f64 {
        self.reservoir_width_um * 0.5
    }
}

impl CameraConfig {
    pub fn validate(&self) -> crate::params::ParamResult {
        use crate::params::{count_in, positive};
        count_in("width_px", self.width_px as usize, 16, 16384)?;
        count_in("height_px", self.height_px as usize, 16, 16384)?;
        positive("nominal_um_per_px", self.nominal_um_per_px)
    }
}
