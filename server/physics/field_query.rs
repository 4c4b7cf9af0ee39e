//! One field query, parsed and checked once: the four currents as text (`FromStr for
//! Currents`), the point, the bead's diameter, each checked against the rig's limits
//! ([`FieldQueryLimits`]) by [`FieldQuery::new`], and answered by [`FieldQuery::report`].
//! `microsteer field` and `GET /api/v1/field` both build one; `GET /api/v1/fieldmap` and the
//! other subcommands that take `--currents` use the same parser and current check.
//!
//! Every refusal names the value that is wrong ([`FieldQueryError::field`]: `x_um`, `y_um`,
//! `currents` or `diameter_um`); nothing is clipped.

use std::str::FromStr;

use super::{BeadModel, CoilId, CurrentLimitError, Currents, FieldModel, FieldReport};
use super::{ParticleConfig, WaterConfig};
use crate::geometry::PointError;
use crate::params::{ParamError, Range};

/// Why a text is not four currents "I1,I2,I3,I4" [A] (+x, -x, +y, -y).
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum CurrentsSyntaxError {
    #[error("expected 4 currents in the order +x,-x,+y,-y, got {0}")]
    Count(usize),
    #[error("current of coil {coil} is `{text}`, not a finite number")]
    NotFinite { coil: CoilId, text: String },
}

/// Four comma-separated currents [A] in the order +x, -x, +y, -y, each a finite number
/// (spaces around them allowed). The limit is not checked here: it belongs to the rig
/// ([`Currents::check_limit`], [`FieldQueryLimits::check_currents`]).
impl FromStr for Currents {
    type Err = CurrentsSyntaxError;

    fn from_str(text: &str) -> Result<Currents, CurrentsSyntaxError> {
        let parts: Vec<&str> = text.split(',').map(str::trim).collect();
        if parts.len() != 4 {
            return Err(CurrentsSyntaxError::Count(parts.len()));
        }
        let mut currents = [0.0; 4];
        for ((slot, part), coil) in currents.iter_mut().zip(&parts).zip(CoilId::ALL) {
            *slot = part
                .parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| CurrentsSyntaxError::NotFinite {
                    coil,
                    text: part.to_string(),
                })?;
        }
        Ok(Currents(currents))
    }
}

/// What a field query is checked against: the rig's, from its configuration
/// (`config::field_query_limits`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FieldQueryLimits {
    /// `rig.reservoir_width_um`: the point must lie in the reservoir.
    pub reservoir_width_um: f64,
    /// `coils.max_current_a`: every current within ±this [A].
    pub max_current_a: f64,
    /// `particle.diameter_um`: the bead when the query names none [um].
    pub default_diameter_um: f64,
}

impl FieldQueryLimits {
    /// A bead's diameter [um]: from 10 nm (smaller is no bead the model describes, and a
    /// diameter of 1e-300 um underflows its drag to 0/0) to the reservoir's width.
    pub fn bead_diameter_um(&self) -> Range {
        Range::closed(0.01, self.reservoir_width_um)
    }

    /// Every current a finite number within ±`max_current_a` (never clipped).
    pub fn check_currents(&self, currents: &Currents) -> Result<(), CurrentLimitError> {
        currents.check_limit(self.max_current_a)
    }
}

/// Why a field query was refused.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum FieldQueryError {
    #[error(transparent)]
    Point(#[from] PointError),
    #[error(transparent)]
    Currents(#[from] CurrentLimitError),
    #[error("{}: {}", .0.key, .0.message)]
    Diameter(ParamError),
}

impl FieldQueryError {
    /// The query's value that is wrong: `x_um`, `y_um`, `currents` or `diameter_um`.
    pub fn field(&self, reservoir_width_um: f64) -> &'static str {
        match self {
            FieldQueryError::Point(e) => e.axis(reservoir_width_um),
            FieldQueryError::Currents(_) => "currents",
            FieldQueryError::Diameter(_) => "diameter_um",
        }
    }

    /// The message without the field's name in front (for an answer that names it apart).
    pub fn message(&self) -> String {
        match self {
            FieldQueryError::Diameter(e) => e.message.clone(),
            other => other.to_string(),
        }
    }
}

/// Field, grad(B^2), force and velocity of a bead at a point for four currents: checked.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FieldQuery {
    /// The point, rig frame [um]; inside the reservoir.
    pub x_um: f64,
    pub y_um: f64,
    /// Within the coils' limit.
    pub currents: Currents,
    /// The bead's diameter [um], within [`FieldQueryLimits::bead_diameter_um`].
    pub diameter_um: f64,
}

impl FieldQuery {
    /// The query, or the first of its values that is wrong (the point, then the currents, then
    /// the diameter). `diameter_um` left out is the configured bead's.
    pub fn new(
        x_um: f64,
        y_um: f64,
        currents: Currents,
        diameter_um: Option<f64>,
        limits: &FieldQueryLimits,
    ) -> Result<FieldQuery, FieldQueryError> {
        crate::geometry::check_in_reservoir("point", x_um, y_um, limits.reservoir_width_um)?;
        limits.check_currents(&currents)?;
        let diameter_um = diameter_um.unwrap_or(limits.default_diameter_um);
        limits
            .bead_diameter_um()
            .check("diameter_um", diameter_um)
            .map_err(FieldQueryError::Diameter)?;
        Ok(FieldQuery {
            x_um,
            y_um,
            currents,
            diameter_um,
        })
    }

    /// The answer from `field` for a bead of this diameter made of `particle` in `water`.
    pub fn report(
        &self,
        field: &dyn FieldModel,
        particle: &ParticleConfig,
        water: &WaterConfig,
    ) -> FieldReport {
        let bead = BeadModel::new(particle, water, self.diameter_um);
        FieldReport::at(
            field,
            &bead,
            self.diameter_um,
            self.x_um,
            self.y_um,
            &self.currents,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const LIMITS: FieldQueryLimits = FieldQueryLimits {
        reservoir_width_um: 5000.0,
        max_current_a: 0.8,
        default_diameter_um: 100.0,
    };

    #[test]
    fn currents_parse_four_finite_numbers_and_name_the_coil_that_is_not() {
        assert_eq!(
            " 0.5, -0.25,0 ,1e-1".parse::<Currents>(),
            Ok(Currents([0.5, -0.25, 0.0, 0.1]))
        );
        assert_eq!(
            "1,2,3".parse::<Currents>(),
            Err(CurrentsSyntaxError::Count(3))
        );
        let e = "0,abc,0,0".parse::<Currents>().unwrap_err();
        assert!(e.to_string().contains("coil -x"), "{e}");
        let e = "0,0,NaN,0".parse::<Currents>().unwrap_err();
        assert!(e.to_string().contains("not a finite number"), "{e}");
    }

    #[test]
    fn a_query_is_refused_by_the_name_of_the_value_that_is_wrong() {
        let ok = Currents([0.8, 0.0, 0.0, 0.0]);
        let field = |x, y, c, d| {
            FieldQuery::new(x, y, c, d, &LIMITS)
                .unwrap_err()
                .field(LIMITS.reservoir_width_um)
        };
        assert_eq!(field(f64::NAN, 0.0, ok, None), "x_um");
        assert_eq!(field(0.0, 2600.0, ok, None), "y_um");
        assert_eq!(field(2600.0, 0.0, ok, None), "x_um");
        assert_eq!(
            field(0.0, 0.0, Currents([0.0, 0.0, 0.9, 0.0]), None),
            "currents"
        );
        assert_eq!(field(0.0, 0.0, ok, Some(-5.0)), "diameter_um");
        assert_eq!(field(0.0, 0.0, ok, Some(0.001)), "diameter_um");
        let q = FieldQuery::new(0.0, 0.0, ok, None, &LIMITS).unwrap();
        assert_eq!(q.diameter_um, 100.0);
    }
}
