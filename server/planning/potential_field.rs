//! The potential field method of thesis Part II III-A (eq. 22-24; `TController::GetPotentialVector`).
//!
//! - Attraction: homogeneous, `F_a` towards the (sub-)target whatever the distance.
//! - Repulsion of each obstacle in view, along the outward normal `n` from its centre:
//!   `d = r_f - r_o` (eq. 22, `r_f` the bead's distance from the obstacle centre, `r_o` its
//!   radius); `F_o = (b - d) F_r / b * n` for `0 <= d <= b` (eq. 23, `b` the boundary width);
//!   `F_r n`, the maximum, inside the obstacle (`d < 0`); nothing beyond the boundary.
//! - Total: `F_a + sum_i F_o^i` over the obstacles (eq. 24).
//!
//! The output for the controller is a **force direction request** in the rig frame: the total
//! divided by `F_a` and clipped to length 1. Length 1 asks for the largest force the controller
//! allows in that direction; shorter asks for that fraction of it; zero asks for nothing. Where
//! attraction and repulsion cancel the bead sits in a local minimum (thesis Fig. 14): the result
//! says so, and [`StuckDetector`](super::StuckDetector) catches the bead that oscillates there.
//!
//! Pure: imports nothing from tokio, axum, serialport or wgpu.

use nalgebra::Vector2;

use super::planning_config::PlanningConfig;
use crate::geometry::RigPointUm;

use super::obstacle::Circle;

/// Gains of eq. 22-24.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PotentialField {
    /// `F_a` [relative units], positive.
    pub attraction: f64,
    /// `F_r` [same units], zero or positive.
    pub repulsion: f64,
    /// Below `equilibrium_fraction * F_a` the field counts as balanced.
    pub equilibrium_fraction: f64,
}

impl Default for PotentialField {
    /// The thesis's experiment (IV-3): attraction 40, repulsion 40.
    fn default() -> Self {
        PotentialField::from_config(&PlanningConfig::default())
    }
}

/// The field at one point, for one target.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PotentialRequest {
    /// Force direction request, rig frame, length in [0, 1] (module doc).
    pub request: Vector2<f64>,
    /// The unclipped total of eq. 24 plus the attraction [relative units].
    pub force: Vector2<f64>,
    /// Attraction and repulsion (nearly) cancel away from the target: a local minimum or saddle.
    pub in_equilibrium: bool,
    /// Obstacles whose boundary contains the point.
    pub obstacles_in_range: usize,
    /// The point lies inside an obstacle.
    pub inside_obstacle: bool,
}

impl PotentialField {
    pub fn from_config(p: &PlanningConfig) -> Self {
        PotentialField {
            attraction: p.attraction,
            repulsion: p.repulsion,
            equilibrium_fraction: p.equilibrium_fraction,
        }
    }

    /// Eq. 23 for one obstacle at `p` [relative units].
    pub fn repulsion_from(
        &self,
        c: &Circle,
        p: RigPointUm,
        away_hint: Vector2<f64>,
    ) -> Vector2<f64> {
        let offset = p - c.centre_um();
        let r_f = offset.norm();
        let d = r_f - c.radius_um; // eq. 22
        if d > c.boundary_um {
            return Vector2::zeros();
        }
        let n = if r_f > 1e-9 {
            offset / r_f
        } else if away_hint.norm() > 1e-12 {
            away_hint.normalize()
        } else {
            Vector2::x()
        };
        let magnitude = if d <= 0.0 || c.boundary_um <= 0.0 {
            self.repulsion
        } else {
            (c.boundary_um - d) * self.repulsion / c.boundary_um
        };
        n * magnitude
    }

    /// The field at `p` for `target` among `circles` (eq. 22-24) and the request built from it.
    pub fn evaluate(
        &self,
        p: RigPointUm,
        target: RigPointUm,
        circles: &[Circle],
    ) -> PotentialRequest {
        let to_target = target - p;
        let dist = to_target.norm();
        let attract = if dist > 1e-9 {
            to_target * (self.attraction / dist)
        } else {
            Vector2::zeros()
        };
        let mut force = attract;
        let mut in_range = 0;
        let mut inside = false;
        for c in circles {
            let f = self.repulsion_from(c, p, -to_target);
            if f != Vector2::zeros() {
                in_range += 1;
                inside |= c.contains(p);
                force += f;
            }
        }
        let scale = self.attraction.max(f64::MIN_POSITIVE);
        let mut request = force / scale;
        let len = request.norm();
        if len > 1.0 {
            request /= len;
        }
        let in_equilibrium =
            dist > 1e-9 && force.norm() < self.equilibrium_fraction * self.attraction;
        PotentialRequest {
            request,
            force,
            in_equilibrium,
            obstacles_in_range: in_range,
            inside_obstacle: inside,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn c(x: f64, y: f64, r: f64, b: f64) -> Circle {
        Circle {
            x_um: x,
            y_um: y,
            radius_um: r,
            boundary_um: b,
        }
    }

    #[test]
    fn equations_22_to_24() {
        let f = PotentialField {
            attraction: 40.0,
            repulsion: 40.0,
            equilibrium_fraction: 0.1,
        };
        let o = c(0.0, 0.0, 100.0, 100.0);
        // Halfway through the boundary: d = 50, (100 - 50) * 40 / 100 = 20 outwards.
        let r = f.repulsion_from(&o, RigPointUm::new(150.0, 0.0), Vector2::zeros());
        assert!((r - Vector2::new(20.0, 0.0)).norm() < 1e-12);
        // Inside: the maximum; beyond: nothing.
        let r = f.repulsion_from(&o, RigPointUm::new(0.0, -30.0), Vector2::zeros());
        assert!((r - Vector2::new(0.0, -40.0)).norm() < 1e-12);
        assert_eq!(
            f.repulsion_from(&o, RigPointUm::new(0.0, 201.0), Vector2::zeros()),
            Vector2::zeros()
        );
        // Homogeneous attraction: full request far from and near to the target.
        for target in [
            RigPointUm::new(1000.0, 1000.0),
            RigPointUm::new(301.0, 300.0),
        ] {
            let e = f.evaluate(RigPointUm::new(300.0, 300.0), target, &[o]);
            assert!((e.request.norm() - 1.0).abs() < 1e-12);
            assert_eq!(e.obstacles_in_range, 0);
        }
        // Sum (eq. 24) and a balanced point: target behind the obstacle, bead at d = 0.
        let e = f.evaluate(
            RigPointUm::new(-100.0, 0.0),
            RigPointUm::new(500.0, 0.0),
            &[o],
        );
        assert!(e.in_equilibrium && e.request.norm() < 1e-12, "{e:?}");
    }
}
