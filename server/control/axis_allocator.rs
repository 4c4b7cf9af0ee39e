//! Thesis Part I: each axis on its own, only the coil on the side the force points to.
//!
//! The x force goes to +x or -x, the y force to +y or -y, each as if that coil were alone:
//! F_k = Q_k[c][c] I_c^2, so I_c = sqrt(|F_k| / |Q_k[c][c]|), positive. The cross-coupling of the
//! two active coils (PHYSICS.md: with the same sign, +x and +y together give only 0.71 of the
//! one-coil force) is ignored, as in the thesis, and left to the feedback loop. An axis whose
//! current would pass the limit stops at the limit and the answer is marked saturated, so the
//! direction of a large request is not kept.

use nalgebra::Vector2;

use super::allocator::{Allocation, Allocator};
use super::force_map::ForceMap;
use crate::physics::Currents;

#[derive(Clone, Copy, Debug, Default)]
pub struct AxisAllocator;

impl Allocator for AxisAllocator {
    fn name(&self) -> &'static str {
        "axis"
    }

    fn allocate(&mut self, map: &ForceMap, request_n: Vector2<f64>) -> Allocation {
        if !request_n.iter().all(|v| v.is_finite()) {
            return Allocation {
                requested_n: request_n,
                ..Allocation::zero()
            };
        }
        let mut currents = [0.0; 4];
        let mut saturated = false;
        // (axis, coil pulling towards +axis, coil pulling towards -axis)
        for (axis, plus, minus) in [(0, 0, 1), (1, 2, 3)] {
            let f = request_n[axis];
            if f == 0.0 {
                continue;
            }
            let coil = if f > 0.0 { plus } else { minus };
            let per_a2 = map.q[axis][(coil, coil)];
            if per_a2 * f <= 0.0 {
                // This coil does not pull that way here (never inside the reservoir).
                saturated = true;
                continue;
            }
            let i = (f / per_a2).sqrt();
            if i > map.limit_a {
                saturated = true;
            }
            currents[coil] = i.min(map.limit_a);
        }
        let target = if saturated {
            map.force(&Currents(currents))
        } else {
            request_n
        };
        Allocation::evaluate(map, request_n, target, Currents(currents), saturated)
    }

    /// Both axes' coils at the limit in the quadrant of `direction` (the thesis's fastest
    /// motion), or one coil when the direction lies on an axis.
    fn max_force(&mut self, map: &ForceMap, direction: Vector2<f64>) -> Allocation {
        let huge = direction.normalize() * 1e3 * map.one_coil_force_n().max(f64::MIN_POSITIVE);
        let mut out = self.allocate(map, huge);
        out.requested_n = direction;
        out
    }
}
