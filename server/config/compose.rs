//! Building the pure modules' objects from a whole configuration: the composition root for the
//! parts that need more than one section, or a file.

use std::sync::Arc;

use super::{Config, FieldModelKind};
use crate::physics::{solenoid_field_model, FieldModel, FieldModelError, ForceModel, Poly55Field};

/// The field model the controller uses: [`nominal_field_model`] with the field
/// self-calibration applied when its file exists ([`field_calibration_path`], unless
/// `field.apply_calibration = false`): each coil's fitted relative gain, offset and tilt as a
/// [`crate::physics::mismatch::MismatchedField`] (`control::field_identification`). The
/// allocator, the force-authority map and the planner all take it from here. A file that
/// exists but does not read is an error, never silently the nominal model.
pub fn field_model(config: &Config) -> Result<Arc<dyn FieldModel>, FieldModelError> {
    let nominal = nominal_field_model(config)?;
    match load_field_calibration(config)? {
        None => Ok(nominal),
        Some((_, file)) => {
            let params = file
                .params()
                .map_err(|message| FieldModelError::Calibration {
                    path: field_calibration_path(config),
                    message,
                })?;
            Ok(Arc::new(params.apply(nominal, coil_pivots_m(config))))
        }
    }
}

/// The field calibration's file name in the data directory when `field.calibration_file` is
/// empty.
pub const FIELD_CALIBRATION_FILE_NAME: &str = "field_calibration.toml";

/// Where the field calibration is saved and read: `field.calibration_file` (relative to the
/// config file), else `field_calibration.toml` in the data directory, beside the camera's.
pub fn field_calibration_path(config: &Config) -> std::path::PathBuf {
    if config.field.calibration_file.trim().is_empty() {
        config.data_dir().join(FIELD_CALIBRATION_FILE_NAME)
    } else {
        config.resolve(&config.field.calibration_file)
    }
}

/// The field calibration to apply with its text: `None` when `field.apply_calibration` is off
/// or there is no file.
pub fn load_field_calibration(
    config: &Config,
) -> Result<
    Option<(
        String,
        crate::control::field_identification::FieldCalibrationFile,
    )>,
    FieldModelError,
> {
    if !config.field.apply_calibration {
        return Ok(None);
    }
    let path = field_calibration_path(config);
    if !path.exists() {
        return Ok(None);
    }
    let text = std::fs::read_to_string(&path).map_err(|source| FieldModelError::Read {
        path: path.clone(),
        source,
    })?;
    let file = crate::control::field_identification::FieldCalibrationFile::parse_toml(&text)
        .map_err(|message| FieldModelError::Calibration { path, message })?;
    Ok(Some((text, file)))
}

/// Each coil's centre, the point a tilt turns it about: on its axis, the near face's distance
/// plus half the winding's length [m].
pub fn coil_pivots_m(config: &Config) -> [nalgebra::Vector2<f64>; 4] {
    let centre_m = (config.coils.near_face_distance_mm + 0.5 * config.coils.length_mm) * 1e-3;
    crate::physics::CoilId::ALL.map(|c| c.axis() * centre_m)
}

/// The field model the configuration names, without any calibration: the precomputed solenoid
/// grid by default, or the fitted Poly55 surfaces read from `field.poly55_file`. The twin's
/// plant is built on it.
pub fn nominal_field_model(config: &Config) -> Result<Arc<dyn FieldModel>, FieldModelError> {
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

/// Why a configuration's force-authority map could not be computed.
#[derive(Debug, thiserror::Error)]
pub enum AuthorityMapError {
    #[error(transparent)]
    FieldModel(#[from] FieldModelError),
    #[error(transparent)]
    Authority(#[from] crate::authority::AuthorityError),
}

/// The one provider of a configuration's force-authority map: the nominal camera view at
/// `authority::SPEED_MAP_CELLS`, 72 directions, on the CPU path (the reference; lavapipe is
/// slower on this size), from the configuration's field model and bead
/// (`AuthorityMap::over_camera_view`). The loop's speed schedule, `POST /plan` with the time
/// objective, `GET /authoritymap`, `microsteer plan` and the experiment suite all take it
/// from here.
///
/// The map depends only on the rig (coils, field model, bead, water, camera, current limit),
/// never on the scene, and takes tens of seconds on a busy machine, so it is computed once per
/// such rig in a process and shared: keyed by those sections (and a Poly55 file's path), so
/// two configurations that differ in them never share a map. Callers asking for a map being
/// computed wait for that one computation; a failure is not kept (the next caller tries again).
/// The cache holds one map per distinct rig asked for (a few hundred kB each).
pub fn authority_map(
    config: &Config,
) -> Result<Arc<crate::authority::AuthorityMap>, AuthorityMapError> {
    use std::collections::HashMap;
    use std::sync::{Mutex, OnceLock};
    type Slot = Arc<Mutex<Option<Arc<crate::authority::AuthorityMap>>>>;
    static MAPS: OnceLock<Mutex<HashMap<String, Slot>>> = OnceLock::new();
    let key = serde_json::json!({
        "rig": config.rig,
        "coils": config.coils,
        "field": config.field,
        "poly55_path": config.resolve(&config.field.poly55_file),
        // The field calibration in force, by content (a new fit is a new rig's map).
        "field_calibration": load_field_calibration(config)?.map(|(text, _)| text),
        "particle": config.particle,
        "water": config.water,
        "camera": config.camera,
    })
    .to_string();
    let slot = MAPS
        .get_or_init(Default::default)
        .lock()
        .unwrap_or_else(|e| e.into_inner())
        .entry(key)
        .or_default()
        .clone();
    let mut slot = slot.lock().unwrap_or_else(|e| e.into_inner());
    if let Some(map) = slot.as_ref() {
        return Ok(map.clone());
    }
    let model = force_model(config)?;
    let map = Arc::new(crate::authority::AuthorityMap::over_camera_view(
        &model,
        &config.camera,
        config.coils.max_current_a,
        &crate::authority::CpuAuthority,
    )?);
    *slot = Some(map.clone());
    Ok(map)
}

/// What a field query (`microsteer field`, `GET /api/v1/field`, `/fieldmap`) is checked
/// against: the reservoir, the coils' current limit, the configured bead.
pub fn field_query_limits(config: &Config) -> crate::physics::FieldQueryLimits {
    crate::physics::FieldQueryLimits {
        reservoir_width_um: config.rig.reservoir_width_um,
        max_current_a: config.coils.max_current_a,
        default_diameter_um: config.particle.diameter_um,
    }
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
    // The plant is the nominal field moved by the twin's own draws, whatever calibration the
    // controller holds.
    let field = nominal_field_model(config)?;
    if !m.moves_the_field() {
        return Ok((plant, field));
    }
    let mismatched = crate::physics::mismatch::MismatchedField {
        inner: field,
        scale: 1.0 + m.field_scale_error,
        offsets_m: draws.offsets_m,
        gains: draws.gains,
        tilts_rad: draws.tilts_rad,
        pivots_m: coil_pivots_m(config),
    };
    Ok((plant, Arc::new(mismatched)))
}
