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

/// The seeded draws of `[sim.plant]` for one seed: what makes this plant differ from the model
/// beyond the fixed errors.
#[derive(Clone, Debug, PartialEq)]
pub struct PlantDraws {
    /// Each coil's shift in the plane [m]: `coil_offset_um` in a seeded direction plus a normal
    /// draw of `coil_offset_sigma_um` per axis.
    pub offsets_m: [nalgebra::Vector2<f64>; 4],
    /// Each coil's gain, 1 + `coil_gain_sigma` xi.
    pub gains: [f64; 4],
    /// Each coil's in-plane turn about its centre, `coil_tilt_sigma_deg` xi [rad].
    pub tilts_rad: [f64; 4],
    /// The steered bead's diameter factor beyond `diameter_error`, 1 + `diameter_sigma` xi.
    pub diameter_factor: f64,
}

/// [`PlantDraws`] of `config`'s seed. The draws come from a stream of their own of `sim.seed`,
/// in a fixed order whatever the settings (offset directions, gains, tilts, offsets, diameter;
/// each standard normal clipped to +-3), so the same seed gives the same draws scaled by any
/// spread, and the other random sources are unchanged.
pub fn plant_draws(config: &Config) -> PlantDraws {
    use rand::{Rng, SeedableRng};
    use rand_distr::StandardNormal;
    let m = &config.sim.plant;
    let mut rng = rand_xoshiro::Xoshiro256PlusPlus::seed_from_u64(
        config.sim.seed ^ 0x005E_ED0F_C011_u64.wrapping_mul(0x9E37_79B9_7F4A_7C15),
    );
    let directions: [f64; 4] =
        std::array::from_fn(|_| rng.random_range(0.0..std::f64::consts::TAU));
    let mut normal = || -> f64 { rng.sample::<f64, _>(StandardNormal).clamp(-3.0, 3.0) };
    let gain_draws: [f64; 4] = std::array::from_fn(|_| normal());
    let tilt_draws: [f64; 4] = std::array::from_fn(|_| normal());
    let offset_draws: [nalgebra::Vector2<f64>; 4] =
        std::array::from_fn(|_| nalgebra::Vector2::new(normal(), normal()));
    let diameter_draw = normal();
    PlantDraws {
        offsets_m: std::array::from_fn(|i| {
            let a = directions[i];
            (nalgebra::Vector2::new(a.cos(), a.sin()) * m.coil_offset_um
                + offset_draws[i] * m.coil_offset_sigma_um)
                * 1e-6
        }),
        gains: gain_draws.map(|x| 1.0 + m.coil_gain_sigma * x),
        tilts_rad: tilt_draws.map(|x| (m.coil_tilt_sigma_deg * x).to_radians()),
        diameter_factor: 1.0 + m.diameter_sigma * diameter_draw,
    }
}

/// The twin's plant: the configuration with `[sim.plant]`'s errors applied to the bead
/// (alpha, force factor, diameter and its seeded spread) and its field model (every field
/// scaled by 1 + `field_scale_error`; each coil with its seeded gain, tilt about its own centre
/// and offset, [`plant_draws`]). With no errors, the configuration and field model themselves.
/// The controller keeps `config` (issues 15, 25).
pub fn plant(config: &Config) -> Result<(Config, Arc<dyn FieldModel>), FieldModelError> {
    let m = &config.sim.plant;
    let draws = plant_draws(config);
    let mut plant = config.clone();
    plant.particle.alpha_a2_per_n *= (1.0 + m.alpha_error) * m.force_factor;
    plant.particle.diameter_um *= (1.0 + m.diameter_error) * draws.diameter_factor;
    let field = field_model(config)?;
    if !m.moves_the_field() {
        return Ok((plant, field));
    }
    // Each coil's centre: on its axis, the near face's distance plus half the winding's length.
    let centre_m = (config.coils.near_face_distance_mm + 0.5 * config.coils.length_mm) * 1e-3;
    let mismatched = crate::physics::mismatch::MismatchedField {
        inner: field,
        scale: 1.0 + m.field_scale_error,
        offsets_m: draws.offsets_m,
        gains: draws.gains,
        tilts_rad: draws.tilts_rad,
        pivots_m: crate::physics::CoilId::ALL.map(|c| c.axis() * centre_m),
    };
    Ok((plant, Arc::new(mismatched)))
}
