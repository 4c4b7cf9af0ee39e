//! The step from a force request to four coil currents, behind one trait.
//!
//! | allocator | what |
//! | --- | --- |
//! | [`OptimalAllocator`](super::optimal_allocator::OptimalAllocator) (default) | least current for the exact force, within the limits, continuous in time |
//! | [`AxisAllocator`](super::axis_allocator::AxisAllocator) | thesis Part I: each axis alone, one coil per axis |
//! | [`ThesisLmAllocator`](super::thesis_lm_allocator::ThesisLmAllocator) | thesis Part II appendix "Solver issues": Levenberg–Marquardt on its residuals |
//!
//! Every answer carries what it achieves by the forward model, its residual against the
//! (possibly scaled-down) target, and whether it saturated.

use nalgebra::Vector2;
use serde::{Deserialize, Serialize};

use super::force_map::ForceMap;
use crate::physics::Currents;

/// What an allocator answers.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Allocation {
    /// Currents to apply [A], never beyond the limit.
    pub currents: Currents,
    /// What was asked for [N].
    pub requested_n: Vector2<f64>,
    /// What the allocator aimed at: the request, or the request scaled down along its own
    /// direction to what the coils can give [N].
    pub target_n: Vector2<f64>,
    /// What the currents give by the forward model [N].
    pub force_n: Vector2<f64>,
    /// |force - target| [N].
    pub residual_n: f64,
    /// The request was beyond what the coils can give (or a coil hit its limit).
    pub saturated: bool,
}

impl Allocation {
    /// Build the record for `currents` by running the forward model.
    pub fn evaluate(
        map: &ForceMap,
        requested_n: Vector2<f64>,
        target_n: Vector2<f64>,
        currents: Currents,
        saturated: bool,
    ) -> Self {
        let force_n = map.force(&currents);
        Allocation {
            currents,
            requested_n,
            target_n,
            force_n,
            residual_n: (force_n - target_n).norm(),
            saturated,
        }
    }

    pub fn zero() -> Self {
        Allocation {
            currents: Currents::ZERO,
            requested_n: Vector2::zeros(),
            target_n: Vector2::zeros(),
            force_n: Vector2::zeros(),
            residual_n: 0.0,
            saturated: false,
        }
    }
}

/// Force request -> currents.
pub trait Allocator: Send {
    fn name(&self) -> &'static str;

    /// Currents for `request_n` at the map's point.
    fn allocate(&mut self, map: &ForceMap, request_n: Vector2<f64>) -> Allocation;

    /// The largest force along `direction` (any length) and the currents that give it.
    fn max_force(&mut self, map: &ForceMap, direction: Vector2<f64>) -> Allocation;

    /// Forget warm-start state (after a stop, or a jump of the bead).
    fn reset(&mut self) {}
}

/// Which allocator, as named in config, API and CLI.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "kebab-case")]
pub enum AllocatorKind {
    Axis,
    ThesisLm,
    #[default]
    Optimal,
}

impl std::str::FromStr for AllocatorKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "axis" => Ok(AllocatorKind::Axis),
            "thesis-lm" => Ok(AllocatorKind::ThesisLm),
            "optimal" => Ok(AllocatorKind::Optimal),
            other => Err(format!(
                "unknown allocator `{other}`: use axis, thesis-lm or optimal"
            )),
        }
    }
}

impl AllocatorKind {
    pub fn build(self) -> Box<dyn Allocator> {
        match self {
            AllocatorKind::Axis => Box::new(super::axis_allocator::AxisAllocator),
            AllocatorKind::ThesisLm => {
                Box::new(super::thesis_lm_allocator::ThesisLmAllocator::default())
            }
            AllocatorKind::Optimal => {
                Box::new(super::optimal_allocator::OptimalAllocator::default())
            }
        }
    }
}
