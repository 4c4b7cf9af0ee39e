//! A field model moved and scaled against another: the twin's plant when it should differ from
//! the model the controller holds (issue 15, "a harder twin"). Pure.
//!
//! Coil i's unit field in the plant is `scale` times the model's, with the coil moved by
//! `offsets_m[i]` in the plane: b'_i(p) = scale b_i(p - d_i), and the same for the gradient (a
//! rigid shift of one coil, and an error in its turns or its current sense resistor).

use std::sync::Arc;

use nalgebra::Vector2;

use super::field_model::{CoilFields, FieldModel};

/// `inner` with each coil shifted and every field scaled.
pub struct MismatchedField {
    pub inner: Arc<dyn FieldModel>,
    /// Field factor (dimensionless), 1 for none.
    pub scale: f64,
    /// Shift of each coil in the plane, `[+x, -x, +y, -y]` [m].
    pub offsets_m: [Vector2<f64>; 4],
}

impl FieldModel for MismatchedField {
    fn coil_fields(&self, p_m: Vector2<f64>) -> CoilFields {
        let mut out = CoilFields::default();
        for (i, o) in out.iter_mut().enumerate() {
            let f = self.inner.coil_fields(p_m - self.offsets_m[i])[i];
            o.b = f.b * self.scale;
            o.grad = f.grad * self.scale;
        }
        out
    }

    fn describe(&self) -> String {
        let um: Vec<String> = self
            .offsets_m
            .iter()
            .map(|d| format!("({:.0}, {:.0})", d.x * 1e6, d.y * 1e6))
            .collect();
        format!(
            "{} scaled by {:.3}, coils moved by {} um",
            self.inner.describe(),
            self.scale,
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
        let m = MismatchedField {
            inner: Arc::new(Linear),
            scale: 0.5,
            offsets_m: [d, Vector2::zeros(), -d, Vector2::zeros()],
        };
        let p = Vector2::new(3e-3, 4e-3);
        let f = m.coil_fields(p);
        assert!((f[0].b - (p - d) * 0.5).norm() < 1e-15);
        assert!((f[1].b - p * 1.0).norm() < 1e-15);
        assert!((f[2].b - (p + d) * 1.5).norm() < 1e-15);
        assert!((f[3].grad[(0, 0)] - 2.0).abs() < 1e-15);
    }
}
