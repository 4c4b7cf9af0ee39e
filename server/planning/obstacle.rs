//! Circular virtual obstacles in the rig frame: what they are, how they move, and the checks that
//! every obstacle list passes before a planner sees it.
//!
//! Thesis Part II section III and the appendix class `Obstacle`: "All obstacles are circular and
//! have a location and a radius. The update() memberfunction can be called to move the obstacle.
//! Movement will be small and will have a sinusoidal shape." Each obstacle also carries the
//! influence boundary `O_b` of Table I: the ring of width `boundary_um` around it in which the A*
//! weight map (Algorithm 1) and the potential field (eq. 23) feel it.
//!
//! Pure: imports nothing from tokio, axum, serialport or wgpu.

use serde::{Deserialize, Serialize};

use crate::geometry::RigPointUm;
use crate::params::Range;

/// How an obstacle moves. Positions are evaluated at an explicit time, never from a clock.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum ObstacleMotion {
    /// Stays where it is.
    #[default]
    Static,
    /// The thesis's small sinusoidal motion about the base centre:
    /// `c(t) = c0 + (a_x, a_y) * sin(2 pi t / period_s + phase_rad)`.
    Sinusoidal {
        /// Amplitude along x [um].
        amplitude_x_um: f64,
        /// Amplitude along y [um].
        amplitude_y_um: f64,
        /// Period [s], positive.
        period_s: f64,
        /// Phase at t = 0 [rad].
        phase_rad: f64,
    },
    /// Constant velocity from the base centre: `c(t) = c0 + v t`.
    Linear {
        /// Velocity along x [um/s].
        vx_um_s: f64,
        /// Velocity along y [um/s].
        vy_um_s: f64,
    },
}

/// A circular virtual obstacle: base centre, radius `O_r`, influence boundary `O_b`, motion.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct Obstacle {
    /// Centre x at t = 0, rig frame [um].
    pub x_um: f64,
    /// Centre y at t = 0, rig frame [um].
    pub y_um: f64,
    /// Radius `O_r` [um], positive. Cells whose centre lies within it are not walkable.
    pub radius_um: f64,
    /// Width of the influence ring `O_b` outside the radius [um], zero or positive.
    pub boundary_um: f64,
    /// How it moves; static when left out.
    #[serde(default)]
    pub motion: ObstacleMotion,
}

/// An obstacle at one instant: what the weight map and the potential field work on.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Circle {
    /// Centre x [um].
    pub x_um: f64,
    /// Centre y [um].
    pub y_um: f64,
    /// Radius `O_r` [um].
    pub radius_um: f64,
    /// Influence ring width `O_b` [um].
    pub boundary_um: f64,
}

impl Circle {
    /// The centre as a rig-frame point [um].
    pub fn centre_um(&self) -> RigPointUm {
        RigPointUm::new(self.x_um, self.y_um)
    }

    /// True when `p` lies inside or on the obstacle (distance <= radius), Algorithm 1's `d <= O_r`.
    pub fn contains(&self, p: RigPointUm) -> bool {
        (p - self.centre_um()).norm_squared() <= self.radius_um * self.radius_um
    }

    /// True when the open disk of the obstacle meets the segment `a`-`b`: some point of the
    /// segment is closer to the centre than the radius. A segment that only touches the rim does
    /// not cross.
    pub fn crosses_segment(&self, a: RigPointUm, b: RigPointUm) -> bool {
        segment_distance_squared(self.centre_um(), a, b) < self.radius_um * self.radius_um
    }
}

/// Squared distance from `p` to the segment `a`-`b`.
pub fn segment_distance_squared(p: RigPointUm, a: RigPointUm, b: RigPointUm) -> f64 {
    let ab = b - a;
    let len2 = ab.norm_squared();
    let t = if len2 > 0.0 {
        ((p - a).dot(&ab) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (a + ab * t - p).norm_squared()
}

impl Obstacle {
    /// A static obstacle.
    pub fn fixed(x_um: f64, y_um: f64, radius_um: f64, boundary_um: f64) -> Self {
        Obstacle {
            x_um,
            y_um,
            radius_um,
            boundary_um,
            motion: ObstacleMotion::Static,
        }
    }

    /// The obstacle at time `time_s` (thesis `Obstacle::Update()`, as a pure function of time).
    pub fn at(&self, time_s: f64) -> Circle {
        let (dx, dy) = match self.motion {
            ObstacleMotion::Static => (0.0, 0.0),
            ObstacleMotion::Sinusoidal {
                amplitude_x_um,
                amplitude_y_um,
                period_s,
                phase_rad,
            } => {
                let s = (std::f64::consts::TAU * time_s / period_s + phase_rad).sin();
                (amplitude_x_um * s, amplitude_y_um * s)
            }
            ObstacleMotion::Linear { vx_um_s, vy_um_s } => (vx_um_s * time_s, vy_um_s * time_s),
        };
        Circle {
            x_um: self.x_um + dx,
            y_um: self.y_um + dy,
            radius_um: self.radius_um,
            boundary_um: self.boundary_um,
        }
    }
}

/// What an obstacle list must satisfy.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ObstacleLimits {
    /// Half the reservoir side [um] (`rig.reservoir_width_um / 2`); centres beyond it are refused.
    pub half_width_um: f64,
    /// Most obstacles a list may hold (`planning.max_obstacles`).
    pub max_count: usize,
}

/// The ranges of an obstacle's numbers: what [`Obstacle::validate`] checks, and what the
/// OpenAPI document states for the API's obstacles (`api::input_spec`).
impl ObstacleLimits {
    /// `radius_um`: positive, at most the reservoir's width (a wider one covers everything, and
    /// an absurd one, 1e308, overflows the weight map).
    pub fn radius_um(&self) -> Range {
        Range::above(0.0, 2.0 * self.half_width_um)
    }

    /// `boundary_um`: zero or positive, at most the reservoir's width.
    pub fn boundary_um(&self) -> Range {
        Range::closed(0.0, 2.0 * self.half_width_um)
    }

    /// Each coordinate of the centre: inside the reservoir.
    pub fn centre_axis_um(&self) -> Range {
        crate::geometry::reservoir_axis_um(2.0 * self.half_width_um)
    }

    /// `motion.period_s` of a sinusoidal motion: positive.
    pub const PERIOD_S: Range = Range::above(0.0, f64::MAX);
}

/// Why an obstacle list was refused. Each variant names the obstacle (0-based index) and field.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum ObstacleError {
    #[error("{count} obstacles given, at most {max} allowed (planning.max_obstacles)")]
    TooMany { count: usize, max: usize },
    #[error("obstacle {index}: {field} is {value}, not a finite number")]
    NotFinite {
        index: usize,
        field: &'static str,
        value: f64,
    },
    #[error("obstacle {index}: radius_um must be positive, got {radius_um}")]
    RadiusNotPositive { index: usize, radius_um: f64 },
    #[error("obstacle {index}: boundary_um must be zero or positive, got {boundary_um}")]
    BoundaryNegative { index: usize, boundary_um: f64 },
    /// The centre is outside the reservoir ([`crate::geometry::check_in_reservoir`]).
    #[error("obstacle {index}: {source}")]
    CentreOutsideReservoir {
        index: usize,
        source: crate::geometry::PointError,
    },
    #[error("obstacle {index}: motion period_s must be positive, got {period_s}")]
    PeriodNotPositive { index: usize, period_s: f64 },
    /// A radius or influence ring wider than the reservoir: it would cover everything (and an
    /// absurd one, 1e308, overflows the weight map).
    #[error(
        "obstacle {index}: {field} is {value} um, at most the reservoir's width of {max_um} um"
    )]
    LargerThanReservoir {
        index: usize,
        field: &'static str,
        value: f64,
        max_um: f64,
    },
}

impl ObstacleError {
    /// The offending field as the API names it (`obstacles[2].radius_um`), when one is to blame.
    pub fn field(&self) -> Option<String> {
        let (index, field) = match self {
            ObstacleError::TooMany { .. } => return None,
            ObstacleError::NotFinite { index, field, .. }
            | ObstacleError::LargerThanReservoir { index, field, .. } => (*index, *field),
            ObstacleError::RadiusNotPositive { index, .. } => (*index, "radius_um"),
            ObstacleError::BoundaryNegative { index, .. } => (*index, "boundary_um"),
            ObstacleError::CentreOutsideReservoir { index, .. } => (*index, "x_um"),
            ObstacleError::PeriodNotPositive { index, .. } => (*index, "motion.period_s"),
        };
        Some(format!("obstacles[{index}].{field}"))
    }
}

impl Obstacle {
    /// Check one obstacle; `index` is its place in the list, used in the error.
    pub fn validate(&self, index: usize, half_width_um: f64) -> Result<(), ObstacleError> {
        let mut fields = vec![
            ("x_um", self.x_um),
            ("y_um", self.y_um),
            ("radius_um", self.radius_um),
            ("boundary_um", self.boundary_um),
        ];
        match self.motion {
            ObstacleMotion::Static => {}
            ObstacleMotion::Sinusoidal {
                amplitude_x_um,
                amplitude_y_um,
                period_s,
                phase_rad,
            } => fields.extend([
                ("motion.amplitude_x_um", amplitude_x_um),
                ("motion.amplitude_y_um", amplitude_y_um),
                ("motion.period_s", period_s),
                ("motion.phase_rad", phase_rad),
            ]),
            ObstacleMotion::Linear { vx_um_s, vy_um_s } => {
                fields.extend([("motion.vx_um_s", vx_um_s), ("motion.vy_um_s", vy_um_s)])
            }
        }
        for (field, value) in fields {
            if !value.is_finite() {
                return Err(ObstacleError::NotFinite {
                    index,
                    field,
                    value,
                });
            }
        }
        let limits = ObstacleLimits {
            half_width_um,
            max_count: 0,
        };
        if self.radius_um <= limits.radius_um().min {
            return Err(ObstacleError::RadiusNotPositive {
                index,
                radius_um: self.radius_um,
            });
        }
        if self.boundary_um < limits.boundary_um().min {
            return Err(ObstacleError::BoundaryNegative {
                index,
                boundary_um: self.boundary_um,
            });
        }
        for (field, value, range) in [
            ("radius_um", self.radius_um, limits.radius_um()),
            ("boundary_um", self.boundary_um, limits.boundary_um()),
        ] {
            if !range.contains(value) {
                return Err(ObstacleError::LargerThanReservoir {
                    index,
                    field,
                    value,
                    max_um: range.max,
                });
            }
        }
        crate::geometry::check_in_reservoir("centre", self.x_um, self.y_um, half_width_um * 2.0)
            .map_err(|source| ObstacleError::CentreOutsideReservoir { index, source })?;
        if let ObstacleMotion::Sinusoidal { period_s, .. } = self.motion {
            if !ObstacleLimits::PERIOD_S.contains(period_s) {
                return Err(ObstacleError::PeriodNotPositive { index, period_s });
            }
        }
        Ok(())
    }
}

/// Check a whole list: its length, then each obstacle in order (the first fault is reported).
pub fn validate_obstacles(
    obstacles: &[Obstacle],
    limits: &ObstacleLimits,
) -> Result<(), ObstacleError> {
    if obstacles.len() > limits.max_count {
        return Err(ObstacleError::TooMany {
            count: obstacles.len(),
            max: limits.max_count,
        });
    }
    for (index, o) in obstacles.iter().enumerate() {
        o.validate(index, limits.half_width_um)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    const LIMITS: ObstacleLimits = ObstacleLimits {
        half_width_um: 5000.0,
        max_count: 2,
    };

    #[test]
    fn faults_name_the_field() {
        let bad = |o: Obstacle| validate_obstacles(&[o], &LIMITS).unwrap_err().to_string();
        assert!(bad(Obstacle::fixed(0.0, 0.0, -1.0, 10.0)).contains("radius_um"));
        assert!(bad(Obstacle::fixed(0.0, 0.0, 0.0, 10.0)).contains("radius_um"));
        assert!(bad(Obstacle::fixed(f64::NAN, 0.0, 1.0, 10.0)).contains("x_um"));
        assert!(bad(Obstacle::fixed(0.0, 0.0, 1.0, -2.0)).contains("boundary_um"));
        let e = bad(Obstacle::fixed(0.0, 6000.0, 1.0, 2.0));
        assert!(
            e.contains("outside the reservoir") && e.contains("6000"),
            "{e}"
        );
        let mut o = Obstacle::fixed(0.0, 0.0, 1.0, 2.0);
        o.motion = ObstacleMotion::Sinusoidal {
            amplitude_x_um: 1.0,
            amplitude_y_um: 0.0,
            period_s: 0.0,
            phase_rad: 0.0,
        };
        assert!(bad(o).contains("period_s"));
        let three = [Obstacle::fixed(0.0, 0.0, 1.0, 2.0); 3];
        let e = validate_obstacles(&three, &LIMITS).unwrap_err().to_string();
        assert!(
            e.contains("planning.max_obstacles") && e.contains('3'),
            "{e}"
        );
    }

    #[test]
    fn sinusoidal_motion_moves_about_the_base() {
        let mut o = Obstacle::fixed(100.0, 0.0, 50.0, 10.0);
        o.motion = ObstacleMotion::Sinusoidal {
            amplitude_x_um: 20.0,
            amplitude_y_um: 0.0,
            period_s: 4.0,
            phase_rad: 0.0,
        };
        assert!((o.at(0.0).x_um - 100.0).abs() < 1e-12);
        assert!((o.at(1.0).x_um - 120.0).abs() < 1e-9);
        assert!((o.at(3.0).x_um - 80.0).abs() < 1e-9);
    }

    #[test]
    fn segment_crossing_is_geometric() {
        let c = Obstacle::fixed(0.0, 0.0, 10.0, 0.0).at(0.0);
        let p = RigPointUm::new;
        assert!(c.crosses_segment(p(-20.0, 5.0), p(20.0, 5.0)));
        assert!(
            !c.crosses_segment(p(-20.0, 10.0), p(20.0, 10.0)),
            "touching is not crossing"
        );
        assert!(!c.crosses_segment(p(15.0, -20.0), p(15.0, 20.0)));
    }
}
