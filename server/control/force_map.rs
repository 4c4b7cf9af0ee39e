//! The force the coils can put on the steered bead at one point, as a function of the currents.
//!
//! B is linear in the currents, so each force component is a quadratic form:
//! F_k(I) = I^T Q_k I, Q_k[i][j] = (alpha V / 2)(d_k b_i . b_j + b_i . d_k b_j)
//! (PHYSICS.md "Force on the particle"; [`crate::physics::BeadModel::force_matrices`]). This holds
//! below magnetic saturation, which the rig never reaches (|B| < 11 mT against M_s / alpha = 25 mT).
//! Every allocator works on this map; every answer is checked by running it forwards.

use nalgebra::{Matrix2x4, Matrix4, Vector2, Vector4};

use crate::physics::{Currents, ForceModel};

/// The quadratic force model at one point, with the current limit.
#[derive(Clone, Debug, PartialEq)]
pub struct ForceMap {
    /// Q_x, Q_y [N/A^2].
    pub q: [Matrix4<f64>; 2],
    /// Largest current per coil [A].
    pub limit_a: f64,
    /// Stokes drag of the bead [N s/m], to turn forces into velocities.
    pub drag_n_s_per_m: f64,
    /// Where the map holds [um].
    pub position_um: Vector2<f64>,
}

impl ForceMap {
    pub fn at(model: &ForceModel, position_um: Vector2<f64>, limit_a: f64) -> Self {
        let fields = model.field.coil_fields(position_um * 1e-6);
        ForceMap {
            q: model.bead.force_matrices(&fields),
            limit_a,
            drag_n_s_per_m: model.bead.drag_n_s_per_m,
            position_um,
        }
    }

    /// F(I) [N].
    pub fn force(&self, currents: &Currents) -> Vector2<f64> {
        let i = Vector4::from(currents.0);
        Vector2::new(i.dot(&(self.q[0] * i)), i.dot(&(self.q[1] * i)))
    }

    /// dF/dI [N/A]: row k is 2 (Q_k I)^T.
    pub fn jacobian(&self, currents: &Currents) -> Matrix2x4<f64> {
        let i = Vector4::from(currents.0);
        let (a, b) = (self.q[0] * i * 2.0, self.q[1] * i * 2.0);
        Matrix2x4::from_rows(&[a.transpose(), b.transpose()])
    }

    /// Terminal velocity of a force [um/s].
    pub fn velocity_um_s(&self, force_n: Vector2<f64>) -> Vector2<f64> {
        force_n / self.drag_n_s_per_m * 1e6
    }

    /// Force that gives a terminal velocity [N].
    pub fn force_for_velocity(&self, velocity_um_s: Vector2<f64>) -> Vector2<f64> {
        velocity_um_s * 1e-6 * self.drag_n_s_per_m
    }

    /// Force of one coil alone at the limit, along its own pull [N]: the thesis's reference
    /// "one coil at 0.8 A" (about 1.8e-10 N at the centre).
    pub fn one_coil_force_n(&self) -> f64 {
        (0..4)
            .map(|c| {
                Vector2::new(self.q[0][(c, c)], self.q[1][(c, c)]).norm()
                    * self.limit_a
                    * self.limit_a
            })
            .fold(0.0, f64::max)
    }
}
