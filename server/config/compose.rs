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

/// The twin's plant: the configuration with `[sim.plant]`'s errors applied to the bead
/// (alpha, diameter) and its field model (each coil moved by `coil_offset_um` in a direction
/// drawn from the seed, every field scaled by 1 + `field_scale_error`). With no errors, the
/// configuration and field model themselves. The controller keeps `config` (issue 15).
pub fn plant(config: &Config) -> Result<(Config, Arc<dyn FieldModel>), FieldModelError> {
    use rand::{Rng, SeedableRng};
    let m = &config.sim.plant;
    let mut plant = config.clone();
    plant.particle.alpha_a2_per_n *= 1.0 + m.alpha_error;
    plant.particle.diameter_um *= 1.0 + m.diameter_error;
    let field = field_model(config)?;
    if m.coil_offset_um == 0.0 && m.field_scale_error == 0.0 {
        return Ok((plant, field));
    }
    // Its own stream of the seed, so the other random sources are unchanged.
    let mut rng = rand_xoshiro::Xoshiro256PlusPlus::seed_from_u64(
        config.sim.seed ^ 0x005E_ED0F_C011_u64.wrapping_mul(0x9E37_79B9_7F4A_7C15),
    );
    let offsets_m = std::array::from_fn(|_| {
        let a: f64 = rng.random_range(0.0..std::f64::consts::TAU);
        nalgebra::Vector2::new(a.cos(), a.sin()) * m.coil_offset_um * 1e-6
    });
    let mismatched = crate::physics::mismatch::MismatchedField {
        inner: field,
        scale: 1.0 + m.field_scale_error,
        offsets_m,
    };
    Ok((plant, Arc::new(mismatched)))
}
