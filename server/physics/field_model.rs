//! The seam between currents and field: per-coil unit-current field and gradient anywhere in the
//! reservoir plane, behind one trait with several models.
//!
//! The field of an air-core coil is linear in its current, so a model only has to give, for each
//! coil at 1 A, the in-plane field b_i(p) and its gradient; [`superpose`] sums them for any
//! currents: B(p) = sum_i I_i b_i(p) (thesis Part II eq. 8–9). In the plane z = 0 that holds all
//! four coil axes, B_z = 0 by mirror symmetry and B is curl-free, so the in-plane gradient matrix
//! is symmetric (dB_x/dy = dB_y/dx).

use nalgebra::{Matrix2, Vector2};

use super::coils::Currents;

/// Field of one coil at 1 A at one point of the reservoir plane.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct UnitField {
    /// In-plane field per ampere [T/A].
    pub b: Vector2<f64>,
    /// In-plane gradient per ampere [T/(A m)]: `grad[(i, j)] = dB_i / dx_j`.
    pub grad: Matrix2<f64>,
}

/// The four coils' unit fields, in the order `[+x, -x, +y, -y]`.
pub type CoilFields = [UnitField; 4];

/// Anything that can say what each coil's field is at a point of the reservoir plane.
pub trait FieldModel: Send + Sync {
    /// Unit-current field and gradient of every coil at `p_m` (rig frame, metres, z = 0).
    fn coil_fields(&self, p_m: Vector2<f64>) -> CoilFields;

    /// One line for logs and reports: which model, with its settings.
    fn describe(&self) -> String;
}

/// Total field and gradient at a point for given currents.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct FieldSample {
    /// Field [T].
    pub b_t: Vector2<f64>,
    /// Gradient [T/m], `grad[(i, j)] = dB_i / dx_j`.
    pub grad_t_per_m: Matrix2<f64>,
}

impl FieldSample {
    /// grad(|B|^2) = 2 G^T B [T^2/m].
    pub fn grad_b_squared(&self) -> Vector2<f64> {
        2.0 * self.grad_t_per_m.transpose() * self.b_t
    }
}

/// B = sum_i I_i b_i and its gradient.
pub fn superpose(fields: &CoilFields, currents: &Currents) -> FieldSample {
    let mut out = FieldSample::default();
    for (unit, &i) in fields.iter().zip(currents.0.iter()) {
        out.b_t += unit.b * i;
        out.grad_t_per_m += unit.grad * i;
    }
    out
}

/// Fourth-order central difference of a smooth vector field in the plane, used to take the
/// gradient of an analytic field (never of noisy data): f' = (f(-2h) - 8 f(-h) + 8 f(h) - f(2h)) / 12h,
/// truncation error h^4 f^(5) / 30.
pub fn central_gradient(
    f: impl Fn(Vector2<f64>) -> Vector2<f64>,
    p: Vector2<f64>,
    h: f64,
) -> Matrix2<f64> {
    let mut g = Matrix2::zeros();
    for axis in 0..2 {
        let mut e = Vector2::zeros();
        e[axis] = h;
        let d = (f(p - 2.0 * e) - 8.0 * f(p - e) + 8.0 * f(p + e) - f(p + 2.0 * e)) / (12.0 * h);
        g.set_column(axis, &d);
    }
    g
}
