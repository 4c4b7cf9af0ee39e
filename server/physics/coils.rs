//! The four coils: their order, their currents and their geometry.

use nalgebra::Vector2;
use serde::{Deserialize, Serialize};

use super::physics_config::CoilConfig;

/// One of the four coils. The order `[+x, -x, +y, -y]` is used everywhere (API, CLI, CSV,
/// WebSocket, config).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum CoilId {
    #[serde(rename = "+x")]
    PlusX,
    #[serde(rename = "-x")]
    MinusX,
    #[serde(rename = "+y")]
    PlusY,
    #[serde(rename = "-y")]
    MinusY,
}

impl CoilId {
    pub const ALL: [CoilId; 4] = [CoilId::PlusX, CoilId::MinusX, CoilId::PlusY, CoilId::MinusY];

    pub fn index(self) -> usize {
        self as usize
    }

    /// `"+x"`, `"-x"`, `"+y"` or `"-y"`.
    pub fn name(self) -> &'static str {
        ["+x", "-x", "+y", "-y"][self.index()]
    }

    /// Accepts a name (`+x` ...) or an index (`0`..`3`).
    pub fn parse(s: &str) -> Option<CoilId> {
        let s = s.trim();
        CoilId::ALL
            .into_iter()
            .find(|c| c.name() == s || c.index().to_string() == s)
    }

    /// Unit vector from the reservoir centre towards the coil.
    pub fn axis(self) -> Vector2<f64> {
        match self {
            CoilId::PlusX => Vector2::new(1.0, 0.0),
            CoilId::MinusX => Vector2::new(-1.0, 0.0),
            CoilId::PlusY => Vector2::new(0.0, 1.0),
            CoilId::MinusY => Vector2::new(0.0, -1.0),
        }
    }
}

impl std::fmt::Display for CoilId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// Coil currents [A] in the order `[+x, -x, +y, -y]`.
///
/// Sign (PHYSICS.md): a positive current makes that coil's field at the centre point along the
/// coil's axis from the coil towards the centre.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(transparent)]
pub struct Currents(pub [f64; 4]);

impl Currents {
    pub const ZERO: Currents = Currents([0.0; 4]);

    pub fn get(&self, coil: CoilId) -> f64 {
        self.0[coil.index()]
    }

    /// Largest magnitude over the four coils [A].
    pub fn max_abs(&self) -> f64 {
        self.0.iter().fold(0.0, |m, i| m.max(i.abs()))
    }

    /// The values one coil's current [A] may take under the limit `limit_a`: `[-limit_a,
    /// limit_a]` (the check below, and the range the OpenAPI document states for currents).
    pub fn range_a(limit_a: f64) -> crate::params::Range {
        crate::params::Range::closed(-limit_a, limit_a)
    }

    /// The first coil whose current is not a finite number within `±limit_a`, with its value.
    pub fn first_out_of_range(&self, limit_a: f64) -> Option<(CoilId, f64)> {
        let range = Currents::range_a(limit_a);
        CoilId::ALL
            .into_iter()
            .map(|c| (c, self.get(c)))
            .find(|(_, i)| !range.contains(*i))
    }

    /// The one current-limit check: every coil's current a finite number within `±limit_a`
    /// [A] (`coils.max_current_a`). The first coil that is not is named in the error.
    pub fn check_limit(&self, limit_a: f64) -> Result<(), CurrentLimitError> {
        match self.first_out_of_range(limit_a) {
            None => Ok(()),
            Some((coil, current_a)) => Err(CurrentLimitError {
                coil,
                current_a,
                limit_a,
            }),
        }
    }
}

/// A coil current [A] that is not finite, or beyond the limit `±limit_a` [A]. Its text is the
/// one message every edge (CLI, REST, drivers) shows for it.
#[derive(Clone, Copy, Debug, PartialEq, thiserror::Error)]
pub struct CurrentLimitError {
    pub coil: CoilId,
    pub current_a: f64,
    pub limit_a: f64,
}

impl std::fmt::Display for CurrentLimitError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let CurrentLimitError {
            coil,
            current_a,
            limit_a,
        } = self;
        if current_a.is_finite() {
            write!(
                f,
                "current of coil {coil} is {current_a} A, beyond the limit coils.max_current_a of ±{limit_a} A"
            )
        } else {
            write!(
                f,
                "current of coil {coil} is {current_a}, not a finite number"
            )
        }
    }
}

/// Geometry of one coil in SI units, shared by all four (they are equal and placed with
/// 90-degree symmetry).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CoilGeometry {
    /// Winding inner radius [m].
    pub inner_radius_m: f64,
    /// Winding outer radius [m].
    pub outer_radius_m: f64,
    /// Winding length [m].
    pub length_m: f64,
    pub turns: f64,
    /// Distance from the reservoir centre to the near face [m].
    pub near_face_m: f64,
}

impl CoilGeometry {
    pub fn from_config(c: &CoilConfig) -> Self {
        CoilGeometry {
            inner_radius_m: c.inner_diameter_mm * 0.5e-3,
            outer_radius_m: c.outer_diameter_mm * 0.5e-3,
            length_m: c.length_mm * 1e-3,
            turns: c.turns,
            near_face_m: c.near_face_distance_mm * 1e-3,
        }
    }

    /// Distance from the reservoir centre to the far face [m].
    pub fn far_face_m(&self) -> f64 {
        self.near_face_m + self.length_m
    }
}

impl Default for CoilGeometry {
    fn default() -> Self {
        CoilGeometry::from_config(&CoilConfig::default())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_limit_check_names_the_coil_and_the_limit() {
        assert_eq!(Currents([0.8, -0.8, 0.0, 0.1]).check_limit(0.8), Ok(()));
        let e = Currents([0.0, 0.0, 0.9, 0.0]).check_limit(0.8).unwrap_err();
        assert_eq!(e.coil, CoilId::PlusY);
        assert_eq!(
            e.to_string(),
            "current of coil +y is 0.9 A, beyond the limit coils.max_current_a of ±0.8 A"
        );
        let e = Currents([0.0, f64::NAN, 0.0, 0.0])
            .check_limit(0.8)
            .unwrap_err();
        assert_eq!(
            e.to_string(),
            "current of coil -x is NaN, not a finite number"
        );
    }
}
