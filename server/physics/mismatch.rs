//! A field model moved, turned and scaled against another, coil by coil: the twin's plant when
//! it should differ from the model the controller holds (issue 15, "a harder twin"; issue 25,
//! "a twin that does not tell the controller the truth"). Pure.
//!
//! The plant's coil i is the model's coil with its gain multiplied by `gains[i]` (amplifier
//! gain, current-sense resistor, turns: PHYSICS.md gives 1–3 % each), turned in the plane by
//! `tilts_rad[i]` about its own centre `pivots_m[i]` (the mounting; about 1.5 deg), then moved
//! by `offsets_m[i]` (about 0.5 mm). With R = R(theta_i), c = pivots_m[i], d = offsets_m[i],
//! a point p of the rig is, in the model coil's own frame, p' = c + R^T (p - c - d), and
//!
//!   b'_i(p) = g_i R b_i(p'),   G'_i(p) = g_i R G_i(p') R^T
//!
//! (the chain rule: dp'/dp = R^T). With no tilt and unit gains this is the rigid shift
//! b'_i(p) = b_i(p - d) of issue 15.

use std::sync::Arc;

use nalgebra::{Matrix2, Vector2};

use super::field_model::{CoilFields, FieldModel};

/// `inner` with each coil scaled, turned and shifted.
pub struct MismatchedField {
    pub inner: Arc<dyn FieldModel>,
    /// Field factor of every coil (dimensionless), 1 for none.
    pub scale: f64,
    /// Shift of each coil in the plane, `[+x, -x, +y, -y]` [m].
    pub offsets_m: [Vector2<f64>; 4],
    /// Further gain of each coil (dimensionless), 1 for none.
    pub gains: [f64; 4],
    /// In-plane turn of each coil about its centre, counter-clockwise [rad].
    pub tilts_rad: [f64; 4],
    /// Each coil's centre, the point it turns about [m].
    pub pivots_m: [Vector2<f64>; 4],
}

impl MismatchedField {
    /// Only a common scale and rigid shifts (no per-coil gain, no tilt).
    pub fn shifted(inner: Arc<dyn FieldModel>, scale: f64, offsets_m: [Vector2<f64>; 4]) -> Self {
        MismatchedField {
            inner,
            scale,
            offsets_m,
            gains: [1.0; 4],
            tilts_rad: [0.0; 4],
            pivots_m: [Vector2::zeros(); 4],
        }
    }
}

fn rotation(a: f64) -> Matrix2<f64> {
    let (s, c) = a.sin_cos();
    Matrix2::new(c, -s, s, c)
}

impl FieldModel for MismatchedField {
    fn coil_fields(&self, p_m: Vector2<f64>) -> CoilFields {
        let mut out = CoilFields::default();
        for (i, o) in out.iter_mut().enumerate() {
            let g = self.scale * self.gains[i];
            let a = self.tilts_rad[i];
            if a == 0.0 {
                let f = self.inner.coil_fields(p_m - self.offsets_m[i])[i];
                o.b = f.b * g;
                o.grad = f.grad * g;
            } else {
                let r = rotation(a);
                let c = self.pivots_m[i];
                let local = c + r.transpose() * (p_m - c - self.offsets_m[i]);
                let f = self.inner.coil_fields(local)[i];
                o.b = r * f.b * g;
                o.grad = r * f.grad * r.transpose() * g;
            }
        }
        out
    }

    fn describe(&self) -> String {
        let um: Vec<String> = self
            .offsets_m
            .iter()
            .map(|d| format!("({:.0}, {:.0})", d.x * 1e6, d.y * 1e6))
            .collect();
        let gains: Vec<String> = self.gains.iter().map(|g| format!("{g:.3}")).collect();
        let tilts: Vec<String> = self
            .tilts_rad
            .iter()
            .map(|a| format!("{:.2}", a.to_degrees()))
            .collect();
        format!(
            "{} scaled by {:.3}, coil gains {}, coils turned by {} deg and moved by {} um",
            self.inner.describe(),
            self.scale,
            gains.join(", "),
            tilts.join(", "),
            um.join(", ")
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::physics::UnitField;

    struct Linear;
    impl FieldModel for Linear {
        fn coil_fields(&self, p: Vector2<f64>) -> CoilFields {
            std::array::from_fn(|i| UnitField {
                b: p * (i as f64 + 1.0),
                grad: nalgebra::Matrix2::identity() * (i as f64 + 1.0),
            })
        }
        fn describe(&self) -> String {
            "linear".into()
        }
    }

    #[test]
    fn each_coil_is_shifted_and_scaled_on_its_own() {
        let d = Vector2::new(1e-3, -2e-3);
        let m = MismatchedField::shifted(
            Arc::new(Linear),
            0.5,
            [d, Vector2::zeros(), -d, Vector2::zeros()],
        );
        let p = Vector2::new(3e-3, 4e-3);
        let f = m.coil_fields(p);
        assert!((f[0].b - (p - d) * 0.5).norm() < 1e-15);
        assert!((f[1].b - p * 1.0).norm() < 1e-15);
        assert!((f[2].b - (p + d) * 1.5).norm() < 1e-15);
        assert!((f[3].grad[(0, 0)] - 2.0).abs() < 1e-15);
    }

    /// A field of a coil on the x axis: b = (k / |p - c|^2) (p - c) / |p - c|, a point source's
    /// field, its gradient from finite differences by the test itself.
    struct Source {
        at: Vector2<f64>,
    }
    impl Source {
        fn b(&self, p: Vector2<f64>) -> Vector2<f64> {
            let r = p - self.at;
            r / r.norm().powi(3)
        }
    }
    impl FieldModel for Source {
        fn coil_fields(&self, p: Vector2<f64>) -> CoilFields {
            let h = 1e-7;
            let grad = Matrix2::from_columns(&[
                (self.b(p + Vector2::new(h, 0.0)) - self.b(p - Vector2::new(h, 0.0))) / (2.0 * h),
                (self.b(p + Vector2::new(0.0, h)) - self.b(p - Vector2::new(0.0, h))) / (2.0 * h),
            ]);
            std::array::from_fn(|_| UnitField { b: self.b(p), grad })
        }
        fn describe(&self) -> String {
            "source".into()
        }
    }

    /// Turning a coil about its centre turns its whole field with it: at the image of a point
    /// under the turn, the field is the model's there, turned (a statement of geometry, checked
    /// for the field and its gradient by finite differences of the turned field).
    #[test]
    fn a_tilted_coil_turns_its_field_about_its_centre() {
        let centre = Vector2::new(0.035, 0.0);
        let source = Arc::new(Source {
            at: Vector2::new(0.02, 0.0),
        });
        let a = 1.5f64.to_radians();
        let mut m = MismatchedField::shifted(source.clone(), 1.0, [Vector2::zeros(); 4]);
        m.tilts_rad = [a, 0.0, 0.0, 0.0];
        m.pivots_m = [centre; 4];
        m.gains = [1.03, 1.0, 1.0, 1.0];
        let p = Vector2::new(1e-4, -2e-4);
        let r = rotation(a);
        let image = centre + r * (p - centre);
        let turned = m.coil_fields(image)[0];
        let expected = r * source.b(p) * 1.03;
        assert!(
            (turned.b - expected).norm() < 1e-12 * expected.norm(),
            "{turned:?}"
        );
        // The gradient is the derivative of the turned field.
        let h = 1e-7;
        let fd = Matrix2::from_columns(&[
            (m.coil_fields(image + Vector2::new(h, 0.0))[0].b
                - m.coil_fields(image - Vector2::new(h, 0.0))[0].b)
                / (2.0 * h),
            (m.coil_fields(image + Vector2::new(0.0, h))[0].b
                - m.coil_fields(image - Vector2::new(0.0, h))[0].b)
                / (2.0 * h),
        ]);
        assert!(
            (turned.grad - fd).norm() < 1e-4 * fd.norm(),
            "{} vs {fd}",
            turned.grad
        );
        // The other coils are untouched.
        assert!((m.coil_fields(p)[1].b - source.b(p)).norm() < 1e-12 * source.b(p).norm());
    }
}
