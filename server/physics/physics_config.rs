//! The physics' settings: the coils, the field model, the bead and the water, each with its
//! units and defaults in its doc comments and its `validate` beside it (keys relative to the
//! section; `config` composes the sections).

use serde::{Deserialize, Serialize};

use crate::params::{count_in, non_negative, positive, ParamError, ParamResult};

/// The four equal air-core coils on the +x, -x, +y and -y axes, each pointing at the centre.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct CoilConfig {
    /// Winding inner diameter [mm]. Default 10.
    pub inner_diameter_mm: f64,
    /// Winding outer diameter [mm]. Default 39.
    pub outer_diameter_mm: f64,
    /// Winding length along the axis [mm]. Default 30.
    pub length_mm: f64,
    /// Number of turns. Default 1680.
    pub turns: f64,
    /// Distance from the reservoir centre to the coil's near face [mm]. Default 20 (PHYSICS.md).
    pub near_face_distance_mm: f64,
    /// Self inductance [H]. Default 0.025.
    pub inductance_h: f64,
    /// Series resistance [ohm]. Default 12.
    pub resistance_ohm: f64,
    /// Largest current the amplifier delivers, per coil [A]. Default 0.8. Commands beyond it
    /// are refused, never clipped.
    pub max_current_a: f64,
}

impl Default for CoilConfig {
    fn default() -> Self {
        CoilConfig {
            inner_diameter_mm: 10.0,
            outer_diameter_mm: 39.0,
            length_mm: 30.0,
            turns: 1680.0,
            near_face_distance_mm: 20.0,
            inductance_h: 0.025,
            resistance_ohm: 12.0,
            max_current_a: 0.8,
        }
    }
}

impl CoilConfig {
    /// The L/R time constant [s].
    pub fn time_constant_s(&self) -> f64 {
        self.inductance_h / self.resistance_ohm
    }
}

/// Which field model turns currents into a field.
#[derive(Clone, Copy, Debug, Serialize, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum FieldModelKind {
    /// Computed from the coil geometry (thick solenoid), precomputed on a grid.
    Solenoid,
    /// The thesis's fitted 5th-order polynomial surface, loaded from `poly55_file`.
    Poly55,
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct FieldConfig {
    /// `"solenoid"` (default) or `"poly55"`.
    pub model: FieldModelKind,
    /// Gauss–Legendre filaments across the winding thickness. Default 8 (converged to 1e-9).
    pub radial_filaments: usize,
    /// Gauss–Legendre filaments along the winding length. Default 8.
    pub axial_filaments: usize,
    /// Node spacing of the precomputed interpolation grid [um]. Default 250.
    pub grid_spacing_um: f64,
    /// Poly55 coefficient file written by `microsteer fit-field` (relative to the config file).
    /// Default empty; required when `model = "poly55"`.
    pub poly55_file: String,
    /// The field self-calibration (`microsteer identify --field`) applied to the model: per-coil
    /// relative gain, offset and tilt (`control::field_identification`). Empty (the default):
    /// `field_calibration.toml` in the data directory, beside the camera's `calibration.toml`;
    /// else a path relative to the config file. Applied when the file exists.
    pub calibration_file: String,
    /// False: the nominal model even when the calibration file exists. Default true.
    pub apply_calibration: bool,
}

impl Default for FieldConfig {
    fn default() -> Self {
        FieldConfig {
            model: FieldModelKind::Solenoid,
            radial_filaments: 8,
            axial_filaments: 8,
            grid_spacing_um: 250.0,
            poly55_file: String::new(),
            calibration_file: String::new(),
            apply_calibration: true,
        }
    }
}

/// The steered bead (superparamagnetic iron-oxide/PLA sphere).
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct ParticleConfig {
    /// Diameter [um]. Default 100.
    pub diameter_um: f64,
    /// Density [kg/m^3]. Default 1400.
    pub density_kg_m3: f64,
    /// Effective magnetic coefficient alpha in m = alpha V B [A^2/N]. Default 3.7e5: twice the
    /// thesis's VSM value 1.85e5, so that the correct force formula reproduces the measured
    /// ~190 um/s for one coil at 0.8 A (PHYSICS.md, "Calibration of alpha").
    pub alpha_a2_per_n: f64,
    /// Saturation magnetisation M_s [A/m]; the moment is capped at M_s V. Default 9240.
    pub saturation_magnetization_a_per_m: f64,
}

impl Default for ParticleConfig {
    fn default() -> Self {
        ParticleConfig {
            diameter_um: 100.0,
            density_kg_m3: 1400.0,
            alpha_a2_per_n: 3.7e5,
            saturation_magnetization_a_per_m: 9240.0,
        }
    }
}

/// The fluid.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct WaterConfig {
    /// Dynamic viscosity [Pa s]. Default 1.0e-3.
    pub viscosity_pa_s: f64,
    /// Density [kg/m^3]. Default 998.2.
    pub density_kg_m3: f64,
    /// Multiplier on Stokes drag 6 pi eta r, for wall effects and partial immersion. Default 1.0.
    pub drag_factor: f64,
    /// Temperature [K], for Brownian motion. Default 293.15.
    pub temperature_k: f64,
    /// Added-mass coefficient (fraction of the displaced water mass that moves with the bead).
    /// Default 0.5, the value for a sphere.
    pub added_mass_coefficient: f64,
}

impl Default for WaterConfig {
    fn default() -> Self {
        WaterConfig {
            viscosity_pa_s: 1.0e-3,
            density_kg_m3: 998.2,
            drag_factor: 1.0,
            temperature_k: 293.15,
            added_mass_coefficient: 0.5,
        }
    }
}

impl CoilConfig {
    /// Check each value and that the windings are possible (outer beyond inner); the checks
    /// against the reservoir are the whole config's (`config`).
    pub fn validate(&self) -> ParamResult {
        positive("inner_diameter_mm", self.inner_diameter_mm)?;
        positive("outer_diameter_mm", self.outer_diameter_mm)?;
        if self.outer_diameter_mm <= self.inner_diameter_mm {
            return Err(ParamError::new(
                "outer_diameter_mm",
                format!(
                    "must exceed coils.inner_diameter_mm ({}), got {}",
                    self.inner_diameter_mm, self.outer_diameter_mm
                ),
            ));
        }
        positive("length_mm", self.length_mm)?;
        positive("turns", self.turns)?;
        positive("near_face_distance_mm", self.near_face_distance_mm)?;
        // Neighbouring coils (at 90 degrees) must not intersect: the near corner of one winding
        // must clear the other's outer radius.
        if self.near_face_distance_mm < self.outer_diameter_mm * 0.5 {
            return Err(ParamError::new(
                "near_face_distance_mm",
                format!(
                    "neighbouring coils would intersect: must be at least the outer radius {} mm, got {}",
                    self.outer_diameter_mm * 0.5,
                    self.near_face_distance_mm
                ),
            ));
        }
        positive("inductance_h", self.inductance_h)?;
        positive("resistance_ohm", self.resistance_ohm)?;
        positive("max_current_a", self.max_current_a)
    }
}

impl FieldConfig {
    pub fn validate(&self) -> ParamResult {
        count_in("radial_filaments", self.radial_filaments, 1, 64)?;
        count_in("axial_filaments", self.axial_filaments, 1, 64)?;
        positive("grid_spacing_um", self.grid_spacing_um)?;
        if self.model == FieldModelKind::Poly55 && self.poly55_file.trim().is_empty() {
            return Err(ParamError::new(
                "poly55_file",
                "model = \"poly55\" needs a coefficient file (write one with `microsteer fit-field`)",
            ));
        }
        Ok(())
    }
}

impl ParticleConfig {
    pub fn validate(&self) -> ParamResult {
        positive("diameter_um", self.diameter_um)?;
        positive("density_kg_m3", self.density_kg_m3)?;
        positive("alpha_a2_per_n", self.alpha_a2_per_n)?;
        positive(
            "saturation_magnetization_a_per_m",
            self.saturation_magnetization_a_per_m,
        )
    }
}

impl WaterConfig {
    pub fn validate(&self) -> ParamResult {
        positive("viscosity_pa_s", self.viscosity_pa_s)?;
        positive("density_kg_m3", self.density_kg_m3)?;
        positive("drag_factor", self.drag_factor)?;
        positive("temperature_k", self.temperature_k)?;
        non_negative("added_mass_coefficient", self.added_mass_coefficient)
    }
}
