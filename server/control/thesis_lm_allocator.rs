//! Thesis Part II appendix "Solver issues", reproduced: Levenberg–Marquardt on the residual
//! vector F[0] = F_x(I) - F_x,req, F[1] = F_y(I) - F_y,req, F[2] = beta (I . I), F[3] = C,
//! started from the Part I (axis) estimate, with the `levenberg-marquardt` crate.
//!
//! What is kept and what is not: the formulation, the initial guess and the lack of any limit
//! inside the solve are the thesis's; the force model is the correct one
//! (F = (alpha V / 2) grad B^2, not the thesis's double-counted eq. 7), so the comparison shows the
//! solver's behaviour rather than the model error. Residuals are scaled by the one-coil force
//! so that beta is dimensionless per A^2. The thesis found the solution unstable (beads bouncing
//! around, opposing coils cancelling): nothing here prevents that; the experiment suite shows it.
//! Answers beyond the current limit are cut at the limit and marked saturated.

use levenberg_marquardt::{LeastSquaresProblem, LevenbergMarquardt};
use nalgebra::{Matrix4, Owned, Vector2, Vector4, U4};

use super::allocator::{Allocation, Allocator};
use super::axis_allocator::AxisAllocator;
use super::force_map::ForceMap;
use crate::physics::Currents;

#[derive(Clone, Copy, Debug)]
pub struct ThesisLmAllocator {
    /// Weight beta of the current magnitude in the residuals [1/A^2]. Default 0.01.
    pub beta: f64,
    /// The constant residual C (does not change the minimiser). Default 0.
    pub constant: f64,
}

impl Default for ThesisLmAllocator {
    fn default() -> Self {
        ThesisLmAllocator {
            beta: 0.01,
            constant: 0.0,
        }
    }
}

struct Problem<'a> {
    map: &'a ForceMap,
    request_n: Vector2<f64>,
    scale_n: f64,
    beta: f64,
    constant: f64,
    currents: Vector4<f64>,
}

impl LeastSquaresProblem<f64, U4, U4> for Problem<'_> {
    type ResidualStorage = Owned<f64, U4>;
    type JacobianStorage = Owned<f64, U4, U4>;
    type ParameterStorage = Owned<f64, U4>;

    fn set_params(&mut self, x: &Vector4<f64>) {
        self.currents = *x;
    }

    fn params(&self) -> Vector4<f64> {
        self.currents
    }

    fn residuals(&self) -> Option<Vector4<f64>> {
        let f = self.map.force(&Currents(self.currents.into()));
        Some(Vector4::new(
            (f.x - self.request_n.x) / self.scale_n,
            (f.y - self.request_n.y) / self.scale_n,
            self.beta * self.currents.norm_squared(),
            self.constant,
        ))
    }

    fn jacobian(&self) -> Option<Matrix4<f64>> {
        let j = self.map.jacobian(&Currents(self.currents.into())) / self.scale_n;
        let mut out = Matrix4::zeros();
        out.fixed_view_mut::<2, 4>(0, 0).copy_from(&j);
        out.set_row(2, &(self.currents.transpose() * 2.0 * self.beta));
        Some(out)
    }
}

impl Allocator for ThesisLmAllocator {
    fn name(&self) -> &'static str {
        "thesis-lm"
    }

    fn allocate(&mut self, map: &ForceMap, request_n: Vector2<f64>) -> Allocation {
        if !(request_n.iter().all(|v| v.is_finite()) && request_n.norm() > 0.0) {
            return Allocation {
                requested_n: request_n,
                ..Allocation::zero()
            };
        }
        let start = AxisAllocator.allocate(map, request_n).currents;
        let problem = Problem {
            map,
            request_n,
            scale_n: map.one_coil_force_n().max(f64::MIN_POSITIVE),
            beta: self.beta,
            constant: self.constant,
            currents: Vector4::from(start.0),
        };
        let (solved, _report) = LevenbergMarquardt::new().minimize(problem);
        let raw = solved.currents;
        let over = raw.iter().any(|i| !i.is_finite() || i.abs() > map.limit_a);
        let currents = Currents(std::array::from_fn(|k| {
            if raw[k].is_finite() {
                raw[k].clamp(-map.limit_a, map.limit_a)
            } else {
                0.0
            }
        }));
        Allocation::evaluate(map, request_n, request_n, currents, over)
    }

    fn max_force(&mut self, map: &ForceMap, direction: Vector2<f64>) -> Allocation {
        // The thesis had no such query; ask for more than the coils can give and cut.
        let huge = direction.normalize() * 3.0 * map.one_coil_force_n();
        let mut out = self.allocate(map, huge);
        out.requested_n = direction;
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use levenberg_marquardt::differentiate_numerically;

    #[test]
    fn hand_written_jacobian_matches_numerical() {
        // Force matrices are symmetric by construction (BeadModel::force_matrices).
        let symmetric = |m: Matrix4<f64>| (m + m.transpose()) * 0.5;
        let map = ForceMap {
            q: [
                symmetric(Matrix4::from_fn(|i, j| {
                    ((i * 3 + j * 5) % 7) as f64 * 1e-11 - 3e-11
                })),
                symmetric(Matrix4::from_fn(|i, j| {
                    ((i * 2 + j) % 5) as f64 * 1e-11 - 2e-11
                })),
            ],
            limit_a: 0.8,
            drag_n_s_per_m: 1e-6,
            position_um: Vector2::zeros(),
        };
        let mut problem = Problem {
            map: &map,
            request_n: Vector2::new(1e-10, -2e-11),
            scale_n: 1.8e-10,
            beta: 0.01,
            constant: 0.0,
            currents: Vector4::new(0.3, -0.2, 0.5, 0.1),
        };
        let numeric = differentiate_numerically(&mut problem).unwrap();
        let analytic = problem.jacobian().unwrap();
        assert!((numeric - analytic).norm() < 1e-6 * analytic.norm());
    }
}
