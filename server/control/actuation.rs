//! From a controller's demand to coil currents, and the reach a controller may ask about.

use nalgebra::Vector2;

use super::allocator::{Allocation, Allocator};
use super::controller::{Demand, ForceReach};
use super::force_map::ForceMap;
use super::optimal_allocator::OptimalAllocator;
use crate::physics::Currents;

/// Turn `demand` into an allocation at the map's point.
///
/// A direction demand at `fraction` < 1 scales the largest-force currents by sqrt(fraction)
/// (F(sI) = s^2 F(I)), which keeps the direction exactly.
pub fn actuate(demand: &Demand, map: &ForceMap, allocator: &mut dyn Allocator) -> Allocation {
    actuate_with_gain(demand, map, allocator, None)
}

/// [`actuate`] through an identified force gain `M` (issue 26: the bead moves `M F / c`): a
/// velocity demand asks for the model force `M^-1 c v`, a direction demand for the largest
/// force along `M^-1 u` (so that the bead moves along `u`). A singular `M` (never within the
/// identification's bounds) or `None` takes the model as it is; currents are passed on.
pub fn actuate_with_gain(
    demand: &Demand,
    map: &ForceMap,
    allocator: &mut dyn Allocator,
    gain: Option<nalgebra::Matrix2<f64>>,
) -> Allocation {
    let inverse = gain.and_then(|m| m.try_inverse());
    match *demand {
        Demand::Off => Allocation::zero(),
        Demand::Velocity { through_water_um_s } => {
            let force = map.force_for_velocity(through_water_um_s);
            let force = match inverse {
                None => force,
                Some(inv) => inv * force,
            };
            allocator.allocate(map, force)
        }
        Demand::Direction {
            direction,
            fraction,
        } => {
            let direction = match inverse.map(|inv| inv * direction) {
                Some(d) if d.norm() > 0.0 && d.norm().is_finite() => d / d.norm(),
                _ => direction,
            };
            let full = allocator.max_force(map, direction);
            let f = fraction.clamp(0.0, 1.0);
            if f >= 1.0 {
                return full;
            }
            let s = f.sqrt();
            let currents = Currents(full.currents.0.map(|i| i * s));
            Allocation::evaluate(map, direction, full.target_n * f, currents, false)
        }
        Demand::Currents { currents_a } => {
            // The controller keeps within the limit; anything beyond (or not a number) is
            // marked saturated and held at the limit (or zero), never passed on.
            let limit = map.limit_a;
            let within = currents_a.map(|i| {
                if i.is_finite() {
                    i.clamp(-limit, limit)
                } else {
                    0.0
                }
            });
            let saturated = within != currents_a;
            let currents = Currents(within);
            let force = map.force(&currents);
            Allocation::evaluate(map, force, force, currents, saturated)
        }
    }
}

/// The largest speed through the water at one point, from the optimal allocator's
/// largest-force query (the physics, whichever allocator drives the coils).
pub struct MapReach<'a> {
    pub map: &'a ForceMap,
    pub solver: &'a mut OptimalAllocator,
    /// The identified force gain's scalar (issue 26): the bead moves this much faster than
    /// the model says; `None` takes the model as it is.
    pub speed_scale: Option<f64>,
}

impl ForceReach for MapReach<'_> {
    fn max_speed_um_s(&mut self, direction: Vector2<f64>) -> f64 {
        let n = direction.norm();
        if n.is_nan() || n == 0.0 {
            return 0.0;
        }
        let best = self.solver.max_force(self.map, direction);
        let speed = self.map.velocity_um_s(best.force_n).norm();
        match self.speed_scale {
            None => speed,
            Some(g) => speed * g,
        }
    }
}
