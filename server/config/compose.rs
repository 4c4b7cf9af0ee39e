//! Building the pure modules' objects from a whole configuration: the composition root for the
//! parts that need more than one section, or a file.

use std::sync::Arc;

use super::{Config, FieldModelKind};
use crate::physics::{solenoid_field_model, FieldModel, FieldModelError, ForceModel, Poly55Field};

/// The field model the configuration asks for: the precomputed solenoid grid by default, or the
/// fitted Poly55 surfaces read from `field.poly55_file`.
pub fn field_model(config: &Config) -> Result<Arc<dyn FieldModel>, FieldModelError> {
    match config.field.model {
        FieldModelKind::Solenoid => Ok(solenoid_field_model(
            &config.coils,
            &config.field,
            config.reservoir_half_width_m(),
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

/// The field model and the configured bead: what a tick needs to turn currents into force.
pub fn force_model(config: &Config) -> Result<ForceModel, FieldModelError> {
    Ok(ForceModel::new(
        field_model(config)?,
        &config.particle,
        &config.water,
    ))
}
