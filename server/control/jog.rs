//! Jog: the bead driven by hand (a gamepad's stick), as a velocity through the water that lasts
//! only as long as the operator keeps refreshing it.
//!
//! The demand is `Demand::Velocity` (force = drag x velocity, PHYSICS.md), so a stick at rest is
//! zero force and the coils go to zero: releasing the stick stops pushing, and the overdamped bead
//! (velocity time constant ~1 ms) stops with it, drifting only with the water. Each demand holds
//! until `until_s` on the loop's clock (the frame timestamps); a page that stops refreshing it
//! (closed, frozen, its network gone) therefore stops the bead within `loop.jog_timeout_s`,
//! long before the lease lapses.
//!
//! The bounds are checked where the demand is accepted, and a demand outside them is refused by
//! name, never clipped: its speed at most `loop.jog_max_speed_um_s`, and at most what the coils
//! can give in its direction at the bead ([`reach_um_s`], the force-authority map's query at the
//! bead's own position: the largest speed reachable exactly in that direction with every
//! current within `coils.max_current_a`). A demand accepted at one point may be beyond the reach
//! where the bead has moved to; the allocator then gives the largest force along the demand's
//! direction and says so (`saturated`), as in every mode.

use nalgebra::Vector2;

use super::actuation::MapReach;
use super::controller::{ControlOutput, Demand};
use super::force_map::ForceMap;
use super::optimal_allocator::OptimalAllocator;
use crate::physics::ForceModel;

/// One accepted jog demand.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct JogDemand {
    /// Velocity through the water [um/s], rig frame.
    pub velocity_um_s: Vector2<f64>,
    /// Loop time until which it holds, unless refreshed [s].
    pub until_s: f64,
}

impl JogDemand {
    /// The demand in force at loop time `time_s`: zero once it has expired.
    pub fn velocity_at(&self, time_s: f64) -> Vector2<f64> {
        if time_s <= self.until_s {
            self.velocity_um_s
        } else {
            Vector2::zeros()
        }
    }

    /// The controller-shaped answer at `time_s`: a velocity demand, or off when it is zero
    /// (stick released or demand expired), so that the coils carry no current at all.
    pub fn output_at(&self, time_s: f64) -> ControlOutput {
        let v = self.velocity_at(time_s);
        let mut out = ControlOutput::off();
        if v != Vector2::zeros() {
            out.demand = Demand::Velocity {
                through_water_um_s: v,
            };
        }
        out
    }
}

/// The largest speed through the water the coils give the bead at `at_um` exactly along
/// `direction` (any length; zero for a zero direction) with every current within `limit_a`
/// [um/s]: the force-authority map's value at that point and direction.
pub fn reach_um_s(
    model: &ForceModel,
    solver: &mut OptimalAllocator,
    at_um: Vector2<f64>,
    direction: Vector2<f64>,
    limit_a: f64,
) -> f64 {
    use super::controller::ForceReach;
    let map = ForceMap::at(model, at_um, limit_a);
    MapReach {
        map: &map,
        solver,
        speed_scale: None,
    }
    .max_speed_um_s(direction)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_demand_holds_until_it_expires_then_is_off() {
        let jog = JogDemand {
            velocity_um_s: Vector2::new(30.0, -40.0),
            until_s: 2.0,
        };
        assert_eq!(jog.velocity_at(1.9), Vector2::new(30.0, -40.0));
        assert_eq!(jog.velocity_at(2.0), Vector2::new(30.0, -40.0));
        assert_eq!(jog.velocity_at(2.01), Vector2::zeros());
        assert_eq!(
            jog.output_at(1.0).demand,
            Demand::Velocity {
                through_water_um_s: Vector2::new(30.0, -40.0)
            }
        );
        assert_eq!(jog.output_at(2.5).demand, Demand::Off);
        let released = JogDemand {
            velocity_um_s: Vector2::zeros(),
            until_s: 9.0,
        };
        assert_eq!(released.output_at(1.0).demand, Demand::Off);
    }
}
