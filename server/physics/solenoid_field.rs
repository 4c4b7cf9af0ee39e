//! The coil field computed from the coil geometry: the reference model.
//!
//! Each coil is a thick solenoid of uniform current density (PHYSICS.md, "Field model"):
//! N turns spread evenly over radii [a1, a2] and axial positions [s1, s2] (s = distance from the
//! reservoir centre along the coil's axis; s1 is the near face at 20 mm). The winding is
//! integrated with an n_r x n_z Gauss–Legendre grid of circular filaments, each carrying
//! N w_r w_z / 4 ampere-turns per ampere, with the exact loop field of [`super::current_loop`].
//! 8 x 8 filaments converge to about 1e-9 relative (tested against the closed-form on-axis field).
//!
//! This model is exact but costs n_r n_z elliptic evaluations per coil and point; the control
//! loop uses [`super::grid_field::GridField`], precomputed from it.

use nalgebra::{Vector2, Vector3};

use super::coils::{CoilGeometry, CoilId};
use super::current_loop::{loop_field, MU0};
use super::field_model::{central_gradient, CoilFields, FieldModel, UnitField};
use super::gauss_legendre::nodes_and_weights;

/// Step of the central difference that gives the gradient of the exact field [m]. The field
/// varies on the scale of the 15–50 mm distance to the windings, so a 50 um step leaves a
/// truncation error near 1e-13 and a rounding error near 1e-12.
const GRADIENT_STEP_M: f64 = 50e-6;

/// One circular current filament of the winding.
#[derive(Clone, Copy, Debug)]
struct Filament {
    radius_m: f64,
    /// Distance of the filament's plane from the reservoir centre along the coil axis [m].
    axial_m: f64,
    /// Ampere-turns per ampere of coil current.
    weight: f64,
}

/// Four equal thick solenoids, one on each axis.
#[derive(Clone, Debug)]
pub struct SolenoidField {
    geometry: CoilGeometry,
    filaments: Vec<Filament>,
    radial: usize,
    axial: usize,
}

impl SolenoidField {
    pub fn new(geometry: CoilGeometry, radial_filaments: usize, axial_filaments: usize) -> Self {
        let (a1, a2) = (geometry.inner_radius_m, geometry.outer_radius_m);
        let (s1, s2) = (geometry.near_face_m, geometry.far_face_m());
        let mut filaments = Vec::with_capacity(radial_filaments * axial_filaments);
        for (xr, wr) in nodes_and_weights(radial_filaments) {
            for (xz, wz) in nodes_and_weights(axial_filaments) {
                filaments.push(Filament {
                    radius_m: 0.5 * (a1 + a2) + 0.5 * (a2 - a1) * xr,
                    axial_m: 0.5 * (s1 + s2) + 0.5 * (s2 - s1) * xz,
                    weight: geometry.turns * wr * wz * 0.25,
                });
            }
        }
        SolenoidField {
            geometry,
            filaments,
            radial: radial_filaments,
            axial: axial_filaments,
        }
    }

    pub fn geometry(&self) -> &CoilGeometry {
        &self.geometry
    }

    /// Field of `coil` at 1 A at any point in space [T/A] (rig frame, metres; z up out of the
    /// water).
    pub fn field_3d(&self, coil: CoilId, p: Vector3<f64>) -> Vector3<f64> {
        let u2 = coil.axis();
        let u = Vector3::new(u2.x, u2.y, 0.0);
        let along = p.dot(&u);
        let radial = p - u * along;
        let rho = radial.norm();
        let (mut b_rho, mut b_axis) = (0.0, 0.0);
        for f in &self.filaments {
            // The filament's own axis points from the coil towards the centre (-u), so its
            // axial coordinate of p is s - p.u.
            let (br, bz) = loop_field(f.radius_m, rho, f.axial_m - along);
            b_rho += f.weight * br;
            b_axis += f.weight * bz;
        }
        let rho_hat = if rho > 0.0 {
            radial / rho
        } else {
            Vector3::zeros()
        };
        -u * b_axis + rho_hat * b_rho
    }

    /// In-plane field of `coil` at 1 A [T/A].
    pub fn field_in_plane(&self, coil: CoilId, p_m: Vector2<f64>) -> Vector2<f64> {
        let b = self.field_3d(coil, Vector3::new(p_m.x, p_m.y, 0.0));
        Vector2::new(b.x, b.y)
    }
}

impl FieldModel for SolenoidField {
    fn coil_fields(&self, p_m: Vector2<f64>) -> CoilFields {
        CoilId::ALL.map(|coil| {
            let f = |q: Vector2<f64>| self.field_in_plane(coil, q);
            let mut grad = central_gradient(f, p_m, GRADIENT_STEP_M);
            // Curl-free in the plane: both off-diagonal estimates are the same quantity.
            let off = 0.5 * (grad[(0, 1)] + grad[(1, 0)]);
            grad[(0, 1)] = off;
            grad[(1, 0)] = off;
            UnitField { b: f(p_m), grad }
        })
    }

    fn describe(&self) -> String {
        format!(
            "thick solenoid, {} x {} Gauss–Legendre filaments, exact loop field",
            self.radial, self.axial
        )
    }
}

/// Closed-form on-axis field of a thick solenoid per ampere [T/A], at a point on its axis at
/// distance `z_near` from the near face and `z_far` from the far face (signed, positive when the
/// face lies ahead along the axis towards the coil):
/// B = mu0 N / (2 L (a2 - a1)) [f(z_far) - f(z_near)], f(z) = z ln((a2 + sqrt(a2^2 + z^2)) / (a1 + sqrt(a1^2 + z^2))).
pub fn on_axis_thick_solenoid(geometry: &CoilGeometry, z_near: f64, z_far: f64) -> f64 {
    let (a1, a2) = (geometry.inner_radius_m, geometry.outer_radius_m);
    let f = |z: f64| z * ((a2 + (a2 * a2 + z * z).sqrt()) / (a1 + (a1 * a1 + z * z).sqrt())).ln();
    MU0 * geometry.turns / (2.0 * geometry.length_m * (a2 - a1)) * (f(z_far) - f(z_near))
}
