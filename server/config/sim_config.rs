//! `[sim]`: the digital twin (`server/rig/sim`): disturbances, the synthetic camera, the marker
//! plate. Everything it produces is simulated.

use serde::{Deserialize, Serialize};

use crate::params::{count_in, finite, in_range, non_negative, positive, ParamError, ParamResult};

/// The digital twin: everything here describes the simulated world, not the software.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct SimConfig {
    /// Master seed; every random source derives its own stream from it. Default 1.
    pub seed: u64,
    /// Longest physics sub-step [s]; a tick is split into sub-steps no longer than this so the
    /// coil-current lag is resolved. Default 5e-4.
    pub max_substep_s: f64,
    /// Start position of the first bead (the one meant to be steered) [um]. Default -300.
    pub start_x_um: f64,
    /// Default -200.
    pub start_y_um: f64,
    /// Further beads placed at random (seeded) in the field of view. Default 4.
    pub extra_particles: usize,
    /// Smallest extra-bead diameter [um]. Default 60.
    pub extra_diameter_min_um: f64,
    /// Largest extra-bead diameter [um]. Default 110.
    pub extra_diameter_max_um: f64,
    /// Induced dipole–dipole forces between beads (they chain when close). Default true.
    pub dipole_interaction: bool,
    /// Each moving bead entrains the water at the others: the Stokeslet far field of a sphere
    /// of radius a moving at U through the water, u = (3a / 4r)(U + (U . r^) r^) (PHYSICS.md),
    /// held at its contact value inside contact. Default false (`reproduce --robustness`'s
    /// `crowd` scenario switches it on).
    pub hydrodynamic_coupling: bool,
    pub disturbances: DisturbanceConfig,
    pub camera: SimCameraConfig,
    pub marker_plate: MarkerPlateConfig,
    pub plant: PlantMismatchConfig,
    pub timing: SimTimingConfig,
    pub floor: FloorConfig,
    pub thermal: ThermalConfig,
}

/// How the twin's plant differs from the model the controller holds (`[particle]`, `[coils]`,
/// `[field]`): the real rig never matches its model. Every part is a setting; the per-coil
/// parts are drawn from the seed (each coil its own draw, of either sign), so seeds sample the
/// spread. Default: no difference. `reproduce`'s harder twin uses alpha -15 %, diameter +5 %,
/// coils 300 um off, field -5 %; magnitudes for a real rig are in PHYSICS.md ("What a real rig
/// brings that the model does not know").
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct PlantMismatchConfig {
    /// Relative error of the plant's effective alpha: alpha_plant = (1 + e) particle.alpha.
    /// Default 0.
    pub alpha_error: f64,
    /// Relative error of the steered bead's diameter: d_plant = (1 + e) particle.diameter_um.
    /// Default 0.
    pub diameter_error: f64,
    /// Spread of the steered bead's diameter: d_plant is further multiplied by (1 + sigma xi),
    /// xi a standard normal drawn from the seed (clipped to +-3), relative. Default 0.
    pub diameter_sigma: f64,
    /// The plant's force over the model's, on every bead (the coil force scales with alpha
    /// below saturation, so it is applied as alpha_plant = force_factor (1 + alpha_error)
    /// particle.alpha), 0.6..1.4. Default 1.
    pub force_factor: f64,
    /// Each coil moved this far in the plane, in a direction drawn from the seed [um]. Default 0.
    pub coil_offset_um: f64,
    /// Further offset of each coil, each axis a normal draw of this standard deviation from the
    /// seed [um]. Default 0.
    pub coil_offset_sigma_um: f64,
    /// Relative error of every coil's field: B_plant = (1 + e) B_model. Default 0.
    pub field_scale_error: f64,
    /// Per-coil gain error (amplifier gain, current-sense resistor, winding): coil i's field is
    /// further multiplied by (1 + sigma xi_i), xi_i standard normals drawn from the seed.
    /// Default 0.
    pub coil_gain_sigma: f64,
    /// Per-coil in-plane tilt: coil i turned about its own centre by a normal draw of this
    /// standard deviation from the seed [deg]. Default 0.
    pub coil_tilt_sigma_deg: f64,
}

impl Default for PlantMismatchConfig {
    fn default() -> Self {
        PlantMismatchConfig {
            alpha_error: 0.0,
            diameter_error: 0.0,
            diameter_sigma: 0.0,
            force_factor: 1.0,
            coil_offset_um: 0.0,
            coil_offset_sigma_um: 0.0,
            field_scale_error: 0.0,
            coil_gain_sigma: 0.0,
            coil_tilt_sigma_deg: 0.0,
        }
    }
}

impl PlantMismatchConfig {
    pub fn validate(&self) -> ParamResult {
        in_range("alpha_error", self.alpha_error, -0.9, 10.0)?;
        in_range("diameter_error", self.diameter_error, -0.5, 1.0)?;
        in_range("diameter_sigma", self.diameter_sigma, 0.0, 0.15)?;
        in_range("force_factor", self.force_factor, 0.6, 1.4)?;
        in_range("coil_offset_um", self.coil_offset_um, 0.0, 5000.0)?;
        in_range(
            "coil_offset_sigma_um",
            self.coil_offset_sigma_um,
            0.0,
            2000.0,
        )?;
        in_range("field_scale_error", self.field_scale_error, -0.9, 10.0)?;
        in_range("coil_gain_sigma", self.coil_gain_sigma, 0.0, 0.2)?;
        in_range("coil_tilt_sigma_deg", self.coil_tilt_sigma_deg, 0.0, 10.0)
    }

    /// Whether the plant's field differs from the model's at all.
    pub fn moves_the_field(&self) -> bool {
        self.coil_offset_um != 0.0
            || self.coil_offset_sigma_um != 0.0
            || self.field_scale_error != 0.0
            || self.coil_gain_sigma != 0.0
            || self.coil_tilt_sigma_deg != 0.0
    }
}

/// Time between what the camera sees and what the coils do, and the exposure.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct SimTimingConfig {
    /// Commands take effect this many loop periods after they are sent, on top of
    /// `processing_delay_s` (the exposure-to-actuation delay of a real camera: readout of one
    /// frame). Default 0; `reproduce`'s harder twin: 1.
    pub actuation_delay_frames: f64,
    /// Further delay of every command [s] (processing, the serial line). Default 0;
    /// `reproduce`'s harder twin: 0.005.
    pub processing_delay_s: f64,
    /// Exposure time: a moving bead is smeared over the distance it covers in it [s]. Default
    /// 0 (a sharp snapshot); `reproduce`'s harder twin: 0.01.
    pub exposure_s: f64,
    /// Camera timing jitter: each frame is exposed this standard deviation [s] off its nominal
    /// time (a normal draw from the seed, clipped to 0.45 of a period either way), while the
    /// frame carries its nominal timestamp (a software-timestamped camera): the loop is not
    /// told. Default 0.
    pub jitter_s: f64,
    /// Share of frames the camera drops: exposed (the world moves on) but never delivered, so
    /// the loop gets the next one, a period late, with its own timestamp. Default 0.
    pub drop_fraction: f64,
}

impl Default for SimTimingConfig {
    fn default() -> Self {
        SimTimingConfig {
            actuation_delay_frames: 0.0,
            processing_delay_s: 0.0,
            exposure_s: 0.0,
            jitter_s: 0.0,
            drop_fraction: 0.0,
        }
    }
}

impl SimTimingConfig {
    pub fn validate(&self) -> ParamResult {
        in_range(
            "actuation_delay_frames",
            self.actuation_delay_frames,
            0.0,
            10.0,
        )?;
        in_range("processing_delay_s", self.processing_delay_s, 0.0, 1.0)?;
        in_range("exposure_s", self.exposure_s, 0.0, 1.0)?;
        in_range("jitter_s", self.jitter_s, 0.0, 0.1)?;
        in_range("drop_fraction", self.drop_fraction, 0.0, 0.5)
    }
}

/// A bead that has sunk to the reservoir's floor (PHYSICS.md: its net weight is about 11x the
/// one-coil force, so it falls at about 2.2 mm/s and stays there): the wall raises its drag
/// parallel to the floor and the floor holds it by stiction.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct FloorConfig {
    /// The steered bead lies on the floor. Default false (it floats in the water-air boundary
    /// layer, as the thesis picked its beads).
    pub sunk: bool,
    /// Gap between the bead and the floor [um], 0.05..10 (roughness of bead and floor). The
    /// parallel drag is Stokes's times Goldman, Cox & Brenner's lubrication asymptote
    /// f = 0.9588 - (8/15) ln(gap / a) (Chem. Eng. Sci. 22, 637, 1967): 3.0x at 1 um for a
    /// 100 um bead. Default 1.
    pub gap_um: f64,
    /// Coulomb friction of the floor [N]: while the in-plane force on the bead (coils, other
    /// beads, the water's drag at rest) is below it, the bead does not move; above it, it slides
    /// with that much less. Default 5e-11 (about a quarter of one coil's force at the centre).
    pub stiction_n: f64,
}

impl Default for FloorConfig {
    fn default() -> Self {
        FloorConfig {
            sunk: false,
            gap_um: 1.0,
            stiction_n: 5e-11,
        }
    }
}

impl FloorConfig {
    pub fn validate(&self) -> ParamResult {
        in_range("gap_um", self.gap_um, 0.05, 10.0)?;
        in_range("stiction_n", self.stiction_n, 0.0, 1e-8)
    }
}

/// Coil heating warming the water: the coils dissipate R I^2 each (about 25 W in the saturated
/// pattern, PHYSICS.md), the water's temperature rise follows k P with a time constant, and its
/// viscosity follows the temperature (-2.4 %/K near 20 C), so beads speed up over a session.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct ThermalConfig {
    /// Model the heating. Default false.
    pub enabled: bool,
    /// Steady temperature rise of the water per watt dissipated in the coils [K/W]. Default 0.3.
    pub kelvin_per_watt: f64,
    /// Time constant of the water's temperature [s]. Default 120.
    pub time_constant_s: f64,
    /// The water starts this much above the temperature the model assumes [K] (earlier runs of
    /// a session). Default 0.
    pub start_rise_k: f64,
    /// Relative change of viscosity per kelvin: eta = eta_model exp(c dT) [1/K]. Default -0.024.
    pub viscosity_per_k: f64,
}

impl Default for ThermalConfig {
    fn default() -> Self {
        ThermalConfig {
            enabled: false,
            kelvin_per_watt: 0.3,
            time_constant_s: 120.0,
            start_rise_k: 0.0,
            viscosity_per_k: -0.024,
        }
    }
}

impl ThermalConfig {
    pub fn validate(&self) -> ParamResult {
        in_range("kelvin_per_watt", self.kelvin_per_watt, 0.0, 10.0)?;
        positive("time_constant_s", self.time_constant_s)?;
        in_range("start_rise_k", self.start_rise_k, -20.0, 40.0)?;
        in_range("viscosity_per_k", self.viscosity_per_k, -0.1, 0.0)
    }
}

impl Default for SimConfig {
    fn default() -> Self {
        SimConfig {
            seed: 1,
            max_substep_s: 5e-4,
            start_x_um: -300.0,
            start_y_um: -200.0,
            extra_particles: 4,
            extra_diameter_min_um: 60.0,
            extra_diameter_max_um: 110.0,
            dipole_interaction: true,
            hydrodynamic_coupling: false,
            disturbances: DisturbanceConfig::default(),
            camera: SimCameraConfig::default(),
            marker_plate: MarkerPlateConfig::default(),
            plant: PlantMismatchConfig::default(),
            timing: SimTimingConfig::default(),
            floor: FloorConfig::default(),
            thermal: ThermalConfig::default(),
        }
    }
}

/// Seeded disturbances of the twin. They are the world's, set apart from what the estimator
/// is told (`[estimator]` has its own drift statistics): a lab never knows its water exactly.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct DisturbanceConfig {
    /// Stationary standard deviation of the fluid drift velocity, per axis [um/s]. Default 15.
    pub drift_sigma_um_s: f64,
    /// Correlation time of the drift (Ornstein–Uhlenbeck) [s]. Default 3.
    pub drift_correlation_s: f64,
    /// Thermal (Brownian) forcing of the beads. Default true.
    pub brownian: bool,
    /// A slow vortex in the surface flow (Rankine: solid-body rotation inside its radius, the
    /// speed falling as 1/r outside): its azimuthal speed at its radius, positive
    /// counter-clockwise [um/s]. Default 0.
    pub flow_vortex_um_s: f64,
    /// The vortex's core radius [um]. Default 800.
    pub flow_vortex_radius_um: f64,
    /// The vortex's centre [um]. Default 300.
    pub flow_vortex_x_um: f64,
    /// Default -200.
    pub flow_vortex_y_um: f64,
    /// A flow gradient (plane shear): the water moves along x at this rate times y,
    /// u_x = g y [1/s]. Default 0.
    pub flow_shear_per_s: f64,
}

impl Default for DisturbanceConfig {
    fn default() -> Self {
        DisturbanceConfig {
            drift_sigma_um_s: 15.0,
            drift_correlation_s: 3.0,
            brownian: true,
            flow_vortex_um_s: 0.0,
            flow_vortex_radius_um: 800.0,
            flow_vortex_x_um: 300.0,
            flow_vortex_y_um: -200.0,
            flow_shear_per_s: 0.0,
        }
    }
}

/// The simulated camera: its true pose relative to the rig (what calibration must find) and
/// its image formation.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct SimCameraConfig {
    /// True scale [um/px]. Default 2.338 (the nominal 2.34 is what calibration starts from).
    pub um_per_px: f64,
    /// True rotation of the rig axes in the image, counter-clockwise as displayed [deg].
    /// Default 0.6.
    pub rotation_deg: f64,
    /// Where the rig origin appears, right of the image centre [px]. Default 7.3.
    pub offset_x_px: f64,
    /// Where the rig origin appears, below the image centre [px]. Default -4.1.
    pub offset_y_px: f64,
    /// Clean background brightness at the image centre [DN of 255]. Default 190.
    pub background_dn: f64,
    /// Fractional darkening of a bead's body (0..1). Default 0.55.
    pub particle_contrast: f64,
    /// Contrast-to-noise ratio: (background - bead body) / noise sigma at the background level.
    /// Default 12 (PHYSICS.md).
    pub contrast_to_noise: f64,
    /// Share of the noise variance at the background level that is shot noise (the rest is read
    /// noise); shot noise grows with brightness. Default 0.5.
    pub shot_noise_fraction: f64,
    /// Optical blur (Gaussian PSF sigma) [px]. Default 0.9 (NA 0.055 objective, 2.34 um/px).
    pub blur_sigma_px: f64,
    /// Draw the bright centre that lensing puts in real beads. Default true.
    pub lensing: bool,
    /// Radius (Gaussian sigma) of the bright centre as a fraction of the bead radius. Default 0.25.
    pub lens_radius_fraction: f64,
    /// Brightness at the bead centre relative to the background. Default 1.05.
    pub lens_peak: f64,
    /// Illumination gradient: fractional brightness change from one image edge to the other
    /// along `illumination_gradient_deg`. Default 0.1.
    pub illumination_gradient: f64,
    /// Direction of the illumination gradient, counter-clockwise from the image x axis [deg].
    /// Default 30.
    pub illumination_gradient_deg: f64,
    /// Vignetting: fractional brightness drop at the image corners. Default 0.12.
    pub vignetting: f64,
}

impl Default for SimCameraConfig {
    fn default() -> Self {
        SimCameraConfig {
            um_per_px: 2.338,
            rotation_deg: 0.6,
            offset_x_px: 7.3,
            offset_y_px: -4.1,
            background_dn: 190.0,
            particle_contrast: 0.55,
            contrast_to_noise: 12.0,
            shot_noise_fraction: 0.5,
            blur_sigma_px: 0.9,
            lensing: true,
            lens_radius_fraction: 0.25,
            lens_peak: 1.05,
            illumination_gradient: 0.1,
            illumination_gradient_deg: 30.0,
            vignetting: 0.12,
        }
    }
}

/// The marker plate that replaces the reservoir for calibration (thesis appendix "Markers").
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct MarkerPlateConfig {
    /// Distance between the centre dot and its neighbours [um]. Default 300.
    pub dot_spacing_um: f64,
    /// Dot diameter [um]. Default 80.
    pub dot_diameter_um: f64,
    /// Fractional darkening of a dot (0..1). Default 0.8.
    pub dot_contrast: f64,
}

impl Default for MarkerPlateConfig {
    fn default() -> Self {
        MarkerPlateConfig {
            dot_spacing_um: 300.0,
            dot_diameter_um: 80.0,
            dot_contrast: 0.8,
        }
    }
}

impl SimConfig {
    /// Every value; the start point against the reservoir is the whole config's check.
    pub fn validate(&self) -> ParamResult {
        positive("max_substep_s", self.max_substep_s)?;
        finite("start_x_um", self.start_x_um)?;
        finite("start_y_um", self.start_y_um)?;
        count_in("extra_particles", self.extra_particles, 0, 64)?;
        positive("extra_diameter_min_um", self.extra_diameter_min_um)?;
        positive("extra_diameter_max_um", self.extra_diameter_max_um)?;
        if self.extra_diameter_max_um < self.extra_diameter_min_um {
            return Err(ParamError::new(
                "extra_diameter_max_um",
                format!(
                    "must be at least sim.extra_diameter_min_um ({}), got {}",
                    self.extra_diameter_min_um, self.extra_diameter_max_um
                ),
            ));
        }
        self.disturbances
            .validate()
            .map_err(|e| e.within("disturbances"))?;
        self.camera.validate().map_err(|e| e.within("camera"))?;
        self.marker_plate
            .validate()
            .map_err(|e| e.within("marker_plate"))?;
        self.plant.validate().map_err(|e| e.within("plant"))?;
        self.timing.validate().map_err(|e| e.within("timing"))?;
        self.floor.validate().map_err(|e| e.within("floor"))?;
        self.thermal.validate().map_err(|e| e.within("thermal"))
    }
}

impl DisturbanceConfig {
    pub fn validate(&self) -> ParamResult {
        non_negative("drift_sigma_um_s", self.drift_sigma_um_s)?;
        positive("drift_correlation_s", self.drift_correlation_s)?;
        in_range("flow_vortex_um_s", self.flow_vortex_um_s, -500.0, 500.0)?;
        positive("flow_vortex_radius_um", self.flow_vortex_radius_um)?;
        finite("flow_vortex_x_um", self.flow_vortex_x_um)?;
        finite("flow_vortex_y_um", self.flow_vortex_y_um)?;
        in_range("flow_shear_per_s", self.flow_shear_per_s, -1.0, 1.0)
    }
}

impl SimCameraConfig {
    pub fn validate(&self) -> ParamResult {
        positive("um_per_px", self.um_per_px)?;
        finite("rotation_deg", self.rotation_deg)?;
        finite("offset_x_px", self.offset_x_px)?;
        finite("offset_y_px", self.offset_y_px)?;
        in_range("background_dn", self.background_dn, 1.0, 255.0)?;
        in_range("particle_contrast", self.particle_contrast, 0.0, 1.0)?;
        positive("contrast_to_noise", self.contrast_to_noise)?;
        in_range("shot_noise_fraction", self.shot_noise_fraction, 0.0, 1.0)?;
        non_negative("blur_sigma_px", self.blur_sigma_px)?;
        in_range("lens_radius_fraction", self.lens_radius_fraction, 0.0, 1.0)?;
        in_range("lens_peak", self.lens_peak, 0.0, 2.0)?;
        in_range(
            "illumination_gradient",
            self.illumination_gradient,
            0.0,
            1.5,
        )?;
        finite("illumination_gradient_deg", self.illumination_gradient_deg)?;
        in_range("vignetting", self.vignetting, 0.0, 0.9)
    }
}

impl MarkerPlateConfig {
    pub fn validate(&self) -> ParamResult {
        crate::vision::vision_config::check_marker_dots(
            "sim.marker_plate",
            self.dot_spacing_um,
            self.dot_diameter_um,
        )?;
        in_range("dot_contrast", self.dot_contrast, 0.0, 1.0)
    }
}
