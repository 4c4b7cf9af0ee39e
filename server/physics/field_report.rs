//! What the coils do to a bead at one point, as `microsteer field --json` and
//! `GET /api/v1/field` both report it: one type, built by one function.
//!
//! Physics: the field of the four coils superposed ([`super::superpose`]), the force on the bead
//! `F = G m` and its terminal velocity ([`BeadModel`]; PHYSICS.md, thesis Part I section II-B).
//! Units are in the field names; JSON keys are the field names.

use nalgebra::Vector2;
use serde::Serialize;

use super::{superpose, BeadModel, Currents, FieldModel};

/// Field, grad(B^2), force and terminal velocity of a bead at a rig-frame point.
///
/// Fields are declared in alphabetical order so that the JSON keys come out in the same order
/// as the `json!` objects this type replaced.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct FieldReport {
    /// Flux density (Bx, By) [mT].
    pub b_mt: [f64; 2],
    /// Coil currents [A], order +x, -x, +y, -y.
    pub currents_a: [f64; 4],
    /// Bead diameter [um].
    pub diameter_um: f64,
    /// Magnetic force on the bead (Fx, Fy) [N].
    pub force_n: [f64; 2],
    /// grad(|B|^2) [mT^2/mm].
    pub grad_b2_mt2_per_mm: [f64; 2],
    /// The field model that answered ([`FieldModel::describe`]).
    pub model: String,
    /// Terminal velocity of the bead (vx, vy) [um/s].
    pub velocity_um_s: [f64; 2],
    /// The point, rig frame [um].
    pub x_um: f64,
    pub y_um: f64,
}

impl FieldReport {
    /// Evaluate `field` and `bead` (of diameter `diameter_um`, as reported) at `(x_um, y_um)`
    /// for `currents`. The caller checks the point and the currents first.
    pub fn at(
        field: &dyn FieldModel,
        bead: &BeadModel,
        diameter_um: f64,
        x_um: f64,
        y_um: f64,
        currents: &Currents,
    ) -> FieldReport {
        let sample = superpose(
            &field.coil_fields(Vector2::new(x_um, y_um) * 1e-6),
            currents,
        );
        let force_n = bead.magnetic_force(&sample);
        let b_mt = sample.b_t * 1e3;
        // T^2/m -> mT^2/mm: x 1e6 (T^2 -> mT^2) x 1e-3 (per m -> per mm).
        let grad = sample.grad_b_squared() * 1e3;
        let v_um_s = bead.terminal_velocity(force_n) * 1e6;
        FieldReport {
            b_mt: [b_mt.x, b_mt.y],
            currents_a: currents.0,
            diameter_um,
            force_n: [force_n.x, force_n.y],
            grad_b2_mt2_per_mm: [grad.x, grad.y],
            model: field.describe(),
            velocity_um_s: [v_um_s.x, v_um_s.y],
            x_um,
            y_um,
        }
    }
}
