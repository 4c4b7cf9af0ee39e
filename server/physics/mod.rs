//! Physics of the rig: coil fields, the force on a bead, drag. Pure: no I/O, no async, no
//! hardware; SI units inside (metres, tesla, ampere, newton, second), converted at the edges.
//!
//! Sources: `PHYSICS.md` (the rig in numbers, and where the thesis is wrong), thesis Part I
//! section II-B/C and Part II section II-C.

pub mod coils;
pub mod current_loop;
pub mod elliptic;
pub mod field_model;
pub mod field_report;
pub mod gauss_legendre;
pub mod grid_field;
pub mod particle;
pub mod poly55;
pub mod solenoid_field;

use std::sync::Arc;

pub use coils::{CoilGeometry, CoilId, CurrentLimitError, Currents};
pub use field_model::{superpose, CoilFields, FieldModel, FieldSample, UnitField};
pub use field_report::FieldReport;
pub use grid_field::GridField;
pub use particle::BeadModel;
pub use poly55::Poly55Field;
pub use solenoid_field::SolenoidField;

use crate::config::{Config, FieldModelKind};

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
}

/// The field model the configuration asks for: the precomputed solenoid grid by default, or a
/// fitted Poly55 file.
pub fn field_model_from_config(config: &Config) -> Result<Arc<dyn FieldModel>, FieldModelError> {
    match config.field.model {
        FieldModelKind::Solenoid => Ok(GridField::solenoid(
            CoilGeometry::from_config(&config.coils),
            config.field.radial_filaments,
            config.field.axial_filaments,
            config.reservoir_half_width_m(),
            config.field.grid_spacing_um * 1e-6,
        )),
        FieldModelKind::Poly55 => {
            let path = config.resolve(&config.field.poly55_file);
            let text = std::fs::read_to_string(&path).map_err(|source| FieldModelError::Read {
                path: path.clone(),
                source,
            })?;
            let model = Poly55Field::parse_toml(&text)
                .map_err(|source| FieldModelError::Poly55 { path, source })?;
            Ok(Arc::new(model))
        }
    }
}

/// Everything a tick needs to say what the coils do to a bead at a point.
pub struct ForceModel {
    pub field: Arc<dyn FieldModel>,
    pub bead: BeadModel,
}

impl ForceModel {
    pub fn from_config(config: &Config) -> Result<Self, FieldModelError> {
        Ok(ForceModel {
            field: field_model_from_config(config)?,
            bead: BeadModel::new(&config.particle, &config.water, config.particle.diameter_um),
        })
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
