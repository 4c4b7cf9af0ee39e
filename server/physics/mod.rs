//! Physics of the rig: coil fields, the force on a bead, drag. Pure: no I/O, no async, no
//! hardware; SI units inside (metres, tesla, ampere, newton, second), converted at the edges.
//!
//! Sources: `PHYSICS.md` (the rig in numbers, and where the thesis is wrong), thesis Part I
//! section II-B/C and Part II section II-C.

pub mod coils;
pub mod current_loop;
pub mod elliptic;
pub mod field_model;
pub mod field_query;
pub mod field_report;
pub mod gauss_legendre;
pub mod grid_field;
pub mod mismatch;
pub mod particle;
pub mod physics_config;
pub mod poly55;
pub mod solenoid_field;

use std::sync::Arc;

pub use coils::{CoilGeometry, CoilId, CurrentLimitError, Currents};
pub use field_model::{superpose, CoilFields, FieldModel, FieldSample, UnitField};
pub use field_query::{CurrentsSyntaxError, FieldQuery, FieldQueryError, FieldQueryLimits};
pub use field_report::FieldReport;
pub use grid_field::GridField;
pub use particle::BeadModel;
pub use physics_config::{CoilConfig, FieldConfig, FieldModelKind, ParticleConfig, WaterConfig};
pub use poly55::Poly55Field;
pub use solenoid_field::SolenoidField;

/// Why a field model could not be built.
#[derive(Debug, thiserror::Error)]
pub enum FieldModelError {
    #[error("cannot read poly55 file {path}: {source}")]
    Read {
        path: std::path::PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: {source}")]
    Poly55 {
        path: std::path::PathBuf,
        source: poly55::Poly55Error,
    },
    #[error("field calibration {path}: {message}")]
    Calibration {
        path: std::path::PathBuf,
        message: String,
    },
}

/// The thick-solenoid field of the four coils, precomputed on a grid over the reservoir
/// (`field.model = "solenoid"`; the Poly55 model is read from its file by the caller).
pub fn solenoid_field_model(
    coils: &CoilConfig,
    field: &FieldConfig,
    reservoir_half_width_m: f64,
) -> Arc<dyn FieldModel> {
    GridField::solenoid(
        CoilGeometry::from_config(coils),
        field.radial_filaments,
        field.axial_filaments,
        reservoir_half_width_m,
        field.grid_spacing_um * 1e-6,
    )
}

/// Everything a tick needs to say what the coils do to a bead at a point.
pub struct ForceModel {
    pub field: Arc<dyn FieldModel>,
    pub bead: BeadModel,
}

impl ForceModel {
    /// The force on the configured bead in `field`.
    pub fn new(field: Arc<dyn FieldModel>, particle: &ParticleConfig, water: &WaterConfig) -> Self {
        ForceModel {
            field,
            bead: BeadModel::new(particle, water, particle.diameter_um),
        }
    }

    /// Field, force [N] and terminal velocity [m/s] at `p_m` for `currents`.
    pub fn evaluate(&self, p_m: nalgebra::Vector2<f64>, currents: &Currents) -> ForceAtPoint {
        let field = superpose(&self.field.coil_fields(p_m), currents);
        let force_n = self.bead.magnetic_force(&field);
        ForceAtPoint {
            field,
            force_n,
            velocity_m_s: self.bead.terminal_velocity(force_n),
        }
    }
}

/// What [`ForceModel::evaluate`] returns.
#[derive(Clone, Copy, Debug)]
pub struct ForceAtPoint {
    pub field: FieldSample,
    pub force_n: nalgebra::Vector2<f64>,
    pub velocity_m_s: nalgebra::Vector2<f64>,
}
