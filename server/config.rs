//! Configuration: TOML -> typed structs, validated once at load.
//!
//! Every field states its unit in its name and its default in its doc comment; the defaults are
//! the Keuning rig of `PHYSICS.md`. A file may leave out any key (the default applies), but a key
//! the program does not know is an error that names it, so a typo never silently falls back to a
//! default. `config/sim.toml` spells out every key with its default.
//!
//! Pure: no I/O beyond reading the file in [`Config::load`].

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

/// Why a configuration was refused. Messages name the offending key.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("cannot read config file {path}: {source}")]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("config file {path}: {message}")]
    Parse { path: PathBuf, message: String },
    #[error("config key `{key}`: {message}")]
    Invalid { key: String, message: String },
}

impl ConfigError {
    fn invalid(key: &str, message: impl Into<String>) -> Self {
        ConfigError::Invalid {
            key: key.to_string(),
            message: message.into(),
        }
    }
}

/// The whole configuration of one rig (real or simulated).
#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct Config {
    pub rig: RigConfig,
    pub coils: CoilConfig,
    pub field: FieldConfig,
    pub particle: ParticleConfig,
    pub water: WaterConfig,
    pub camera: CameraConfig,
    #[serde(rename = "loop")]
    pub control_loop: LoopConfig,
    pub sim: SimConfig,
    pub planning: PlanningConfig,
    pub control: ControlConfig,
    pub tracker: TrackerConfig,
    pub estimator: EstimatorConfig,
    pub calibration: CalibrationConfig,
    pub server: ServerConfig,
    pub hardware: HardwareConfig,
    pub serial: SerialConfig,
    /// Directory the config file was read from; relative paths inside it resolve against this.
    #[serde(skip)]
    pub base_dir: PathBuf,
}

/// Reservoir geometry (rig frame: origin at the reservoir centre, x right, y up).
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct RigConfig {
    /// Side of the square reservoir [um]. Default 10000.
    pub reservoir_width_um: f64,
    /// Depth of the reservoir [um]. Default 5000 (documentation only: beads float at z = 0).
    pub reservoir_depth_um: f64,
}

impl Default for RigConfig {
    fn default() -> Self {
        RigConfig {
            reservoir_width_um: 10_000.0,
            reservoir_depth_um: 5_000.0,
        }
    }
}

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
}

impl Default for FieldConfig {
    fn default() -> Self {
        FieldConfig {
            model: FieldModelKind::Solenoid,
            radial_filaments: 8,
            axial_filaments: 8,
            grid_spacing_um: 250.0,
            poly55_file: String::new(),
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

/// What the camera is (the same for the real and the simulated rig).
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct CameraConfig {
    /// Frame width [px]. Default 1024.
    pub width_px: u32,
    /// Frame height [px]. Default 768.
    pub height_px: u32,
    /// Nominal scale before calibration [um/px]. Default 2.34.
    pub nominal_um_per_px: f64,
}

impl Default for CameraConfig {
    fn default() -> Self {
        CameraConfig {
            width_px: 1024,
            height_px: 768,
            nominal_um_per_px: 2.34,
        }
    }
}

/// The control loop.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct LoopConfig {
    /// Ticks per second; the twin's camera delivers one frame per tick [Hz]. Default 30.
    pub rate_hz: f64,
    /// A driving mode falls back to idle with a latched fault when the bead has been lost for
    /// this long [s]. Default 0.5.
    pub lost_track_limit_s: f64,
    /// A tick overruns when its processing takes longer than this many loop periods. Default 1.5.
    pub overrun_factor: f64,
    /// Consecutive overruns that latch a fault. Default 5.
    pub overrun_limit: u32,
    /// Frames per second streamed to the dashboard at most [Hz]. Default 30.
    pub stream_fps: f64,
    /// JPEG quality of the streamed frames (1-100). Default 80.
    pub jpeg_quality: u32,
    /// Detect every bead in the frame (for the particle list) every this many ticks. Default 1.
    pub detect_all_every: u32,
    /// Real-time (SCHED_FIFO) priority of the loop thread, 1-99, so a busy machine does not
    /// delay its ticks; 0 keeps normal scheduling. Needs CAP_SYS_NICE (or an rtprio limit);
    /// without it the loop runs at normal priority and says so. Default 20.
    pub realtime_priority: u32,
}

impl Default for LoopConfig {
    fn default() -> Self {
        LoopConfig {
            rate_hz: 30.0,
            lost_track_limit_s: 0.5,
            overrun_factor: 1.5,
            overrun_limit: 5,
            stream_fps: 30.0,
            jpeg_quality: 80,
            detect_all_every: 1,
            realtime_priority: 20,
        }
    }
}

/// The web server.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct ServerConfig {
    /// Address to listen on. Default "127.0.0.1:8080" (this machine only).
    pub bind: String,
    /// Operator token; empty (the default) means: from MICROSTEER_OPERATOR_TOKEN, or a new
    /// random one printed at start.
    pub operator_token: String,
    /// The control lease lapses after this long without a request or heartbeat from its
    /// holder [s]. Default 5.
    pub lease_timeout_s: f64,
    /// Most waypoints accepted. Default 500.
    pub max_waypoints: usize,
    /// Largest request body [bytes]. Default 65536.
    pub max_body_bytes: usize,
    /// Telemetry messages per second per WebSocket client at most [Hz]. Default 30.
    pub telemetry_hz: f64,
    /// The dashboard's files (relative to this config file). Default "../web".
    pub web_dir: String,
    /// Assets served under /static (relative to this config file). Default "../static".
    pub static_dir: String,
}

impl Default for ServerConfig {
    fn default() -> Self {
        ServerConfig {
            bind: "127.0.0.1:8080".into(),
            operator_token: String::new(),
            lease_timeout_s: 5.0,
            max_waypoints: 500,
            max_body_bytes: 65536,
            telemetry_hz: 30.0,
            web_dir: "../web".into(),
            static_dir: "../static".into(),
        }
    }
}

/// Which controller drives, and the gains of each (they can be changed at run time).
#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct ControlConfig {
    /// `"follower"` (default: ours), `"line"` (thesis Part II) or `"pi"` (thesis Part I).
    pub controller: crate::control::ControllerKind,
    /// `"optimal"` (default), `"axis"` (thesis Part I) or `"thesis-lm"` (thesis Part II).
    pub allocator: crate::control::AllocatorKind,
    pub pi: crate::control::PiParams,
    pub line: crate::control::LineParams,
    pub follower: crate::control::FollowerParams,
}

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
    pub disturbances: DisturbanceConfig,
    pub camera: SimCameraConfig,
    pub marker_plate: MarkerPlateConfig,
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
            disturbances: DisturbanceConfig::default(),
            camera: SimCameraConfig::default(),
            marker_plate: MarkerPlateConfig::default(),
        }
    }
}

/// Seeded disturbances of the twin.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct DisturbanceConfig {
    /// Stationary standard deviation of the fluid drift velocity, per axis [um/s]. Default 15.
    pub drift_sigma_um_s: f64,
    /// Correlation time of the drift (Ornstein–Uhlenbeck) [s]. Default 3.
    pub drift_correlation_s: f64,
    /// Thermal (Brownian) forcing of the beads. Default true.
    pub brownian: bool,
}

impl Default for DisturbanceConfig {
    fn default() -> Self {
        DisturbanceConfig {
            drift_sigma_um_s: 15.0,
            drift_correlation_s: 3.0,
            brownian: true,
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

/// Motion planning around virtual obstacles (thesis Part II section III; `server/planning/`).
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct PlanningConfig {
    /// A* grid columns over the camera's field of view [cells], 2..=1024. Default 64 (thesis).
    pub grid_width_cells: u32,
    /// A* grid rows [cells], 2..=768. Default 48 (thesis).
    pub grid_height_cells: u32,
    /// G_w,max of thesis Algorithm 1: the weight at an obstacle's edge, falling linearly to 0 at
    /// its boundary [cost units; a free orthogonal move costs 10], 1..=255. Default 100.
    pub max_weight: u32,
    /// Most obstacles accepted at once, 1..=1024. Default 32.
    pub max_obstacles: usize,
    /// A* heuristic: "octile" (default; optimal), "manhattan" (thesis eq. 25), "chebyshev",
    /// "euclidean".
    pub heuristic: crate::planning::Heuristic,
    /// Waypoints from the A* path: "los" (default; thesis Algorithm 2), "none", "any-angle".
    pub smoothing: crate::planning::Smoothing,
    /// "combined" (default; A* waypoints as sub-targets of the potential field, thesis III-C) or
    /// "potential" (the field alone, towards the goal; falls back to A* sub-targets when stuck).
    pub mode: crate::planning::PlannerMode,
    /// F_a, the homogeneous attraction to the (sub-)target [relative units; only the ratio to
    /// `repulsion` matters; a request of length 1 is F_a]. Default 40 (thesis IV-3).
    pub attraction: f64,
    /// F_r of thesis eq. 23, the repulsion at an obstacle's edge [same units]. Default 40.
    pub repulsion: f64,
    /// The field is "in equilibrium" (a local minimum, thesis Fig. 14) when its magnitude is below
    /// this fraction of `attraction` away from the target [fraction], 0..=1. Default 0.1.
    pub equilibrium_fraction: f64,
    /// A sub-target counts as reached within this distance [um]. Default 50.
    pub switch_radius_um: f64,
    /// The goal counts as reached within this distance [um]. Default 20.
    pub arrival_radius_um: f64,
    /// The bead is stuck when it stays within `stuck_distance_um` for this long [s]. Default 3.
    pub stuck_time_s: f64,
    /// See `stuck_time_s` [um]. Default 30.
    pub stuck_distance_um: f64,
    /// Replan when an obstacle has moved this far since the last plan [um]. Default 10.
    pub replan_distance_um: f64,
    /// A replan slower than this [ms] throttles replanning to once per
    /// `throttled_replan_interval_s`; the potential field avoids moving obstacles in between.
    /// Default 10.
    pub replan_budget_ms: f64,
    /// See `replan_budget_ms` [s]. Default 1.
    pub throttled_replan_interval_s: f64,
}

impl Default for PlanningConfig {
    fn default() -> Self {
        PlanningConfig {
            grid_width_cells: 64,
            grid_height_cells: 48,
            max_weight: 100,
            max_obstacles: 32,
            heuristic: crate::planning::Heuristic::Octile,
            smoothing: crate::planning::Smoothing::LineOfSight,
            mode: crate::planning::PlannerMode::Combined,
            attraction: 40.0,
            repulsion: 40.0,
            equilibrium_fraction: 0.1,
            switch_radius_um: 50.0,
            arrival_radius_um: 20.0,
            stuck_time_s: 3.0,
            stuck_distance_um: 30.0,
            replan_distance_um: 10.0,
            replan_budget_ms: 10.0,
            throttled_replan_interval_s: 1.0,
        }
    }
}

/// Which tracking algorithm follows the steered bead.
#[derive(Clone, Copy, Debug, Serialize, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum TrackerMode {
    /// Thesis Part I section II-D: ROI, mean-minus-std threshold, three erosions, moments,
    /// area gate.
    Thesis,
    /// Connected components, component choice, subpixel edge fit, error estimate, recovery.
    Refined,
}

impl std::str::FromStr for TrackerMode {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "thesis" => Ok(TrackerMode::Thesis),
            "refined" => Ok(TrackerMode::Refined),
            other => Err(format!(
                "unknown tracker mode `{other}`: use thesis or refined"
            )),
        }
    }
}

/// The particle tracker (`server/vision`). Sizes are in camera pixels unless the name says um.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct TrackerConfig {
    /// `"refined"` (default) or `"thesis"`.
    pub mode: TrackerMode,
    /// Half the side of the square region of interest around the predicted position [px].
    /// Default 48 (the ROI is 96 x 96 px, a 100 um bead is about 43 px across).
    pub roi_half_width_px: u32,
    /// Smallest diameter accepted as a bead [um]. Default 40.
    pub min_diameter_um: f64,
    /// Largest diameter accepted as a single bead [um]; larger dark blobs are split or refused.
    /// Default 140.
    pub max_diameter_um: f64,
    /// A pixel belongs to a dark object when it is darker than the local background by more
    /// than this fraction of the background (refined mode and full-frame detection). Default 0.25.
    pub threshold_depth_fraction: f64,
    /// Detections whose estimated standard error (per axis) exceeds this are reported as lost
    /// rather than used [px]. Default 0.3.
    pub max_error_px: f64,
    /// Largest accepted distance between the predicted and the detected position in one frame
    /// [px]; anything farther is refused, so the track never jumps. Default 30.
    pub max_jump_px: f64,
    /// Refined mode: after a loss, the full-frame search accepts a bead within
    /// `max_jump_px` x (1 + frames lost) of the last position, but never farther than this [px].
    /// Default 150.
    pub recovery_radius_px: f64,
    /// Thesis mode: iterations of the 3 x 3 erosion. Default 3 (thesis Part I II-D).
    pub thesis_erosions: u32,
    /// Thesis mode: the area gate accepts eroded areas within reference x (1 +- this). Default 0.5.
    pub thesis_area_tolerance: f64,
    /// Thesis mode: reference eroded area [px]; 0 calibrates it on the first detection (the
    /// clicked bead). The eroded area is much smaller than pi r^2. Default 0.
    pub thesis_reference_area_px: f64,
    /// All-particles tracking: largest distance between a track's predicted position and a
    /// detection it may be assigned to [px]. Default 25.
    pub assignment_gate_px: f64,
    /// All-particles tracking: a track not seen for more than this many frames is dropped.
    /// Default 5.
    pub max_missed_frames: u32,
}

impl Default for TrackerConfig {
    fn default() -> Self {
        TrackerConfig {
            mode: TrackerMode::Refined,
            roi_half_width_px: 48,
            min_diameter_um: 40.0,
            max_diameter_um: 140.0,
            threshold_depth_fraction: 0.25,
            max_error_px: 0.3,
            max_jump_px: 30.0,
            recovery_radius_px: 150.0,
            thesis_erosions: 3,
            thesis_area_tolerance: 0.5,
            thesis_reference_area_px: 0.0,
            assignment_gate_px: 25.0,
            max_missed_frames: 5,
        }
    }
}

/// Which backend drives the coils.
#[derive(Clone, Copy, Debug, Default, Serialize, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum CoilBackend {
    /// The digital twin's coils (default).
    #[default]
    Sim,
    /// The Arduino firmware on `serial.port` (`server/rig/serial_coils.rs`, `firmware/`).
    Serial,
}

/// What the rig is made of: the twin, or real hardware.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct HardwareConfig {
    /// `"sim"` (default) or `"serial"` (the coil firmware on `serial.port`).
    pub coils: CoilBackend,
    /// `"sim"` (default: the twin's camera), or what OpenCV opens: a device index (`"0"` is
    /// `/dev/video0`), a video file or a stream URL.
    pub camera: String,
}

impl Default for HardwareConfig {
    fn default() -> Self {
        HardwareConfig {
            coils: CoilBackend::Sim,
            camera: "sim".to_string(),
        }
    }
}

/// The serial link to the coil firmware (`firmware/README.md` describes the protocol).
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct SerialConfig {
    /// Path of the serial port, e.g. `/dev/ttyACM0`. Default empty; required when
    /// `hardware.coils = "serial"`.
    pub port: String,
    /// Baud rate [bit/s]; must match `BAUD` in the firmware. Default 115200.
    pub baud: u32,
    /// Longest wait for each reply [ms]. Default 100.
    pub reply_timeout_ms: u64,
    /// Longest wait for the firmware to answer after the port opens [ms]; an Uno resets when
    /// its port opens and needs about 1.5 s to boot. Default 3000.
    pub open_timeout_ms: u64,
    /// A heartbeat (PING) goes out when no command has for this long [ms]; at most half of
    /// `firmware_watchdog_ms`. Default 250.
    pub heartbeat_ms: u64,
    /// The firmware zeroes the coils by itself when no valid command arrives for this long
    /// [ms], 20..=60000; sent to the firmware when the port opens. Default 1000.
    pub firmware_watchdog_ms: u32,
    /// ZERO commands tried before `safe_off` gives up, 1..=10. Default 3.
    pub safe_off_attempts: u32,
}

impl Default for SerialConfig {
    fn default() -> Self {
        SerialConfig {
            port: String::new(),
            baud: 115_200,
            reply_timeout_ms: 100,
            open_timeout_ms: 3000,
            heartbeat_ms: 250,
            firmware_watchdog_ms: 1000,
            safe_off_attempts: 3,
        }
    }
}

impl SerialConfig {
    /// Check every value; errors name the key below `serial.`. `needs_port`: the coils are
    /// driven over this link, so `port` must be given.
    pub fn validate(&self, needs_port: bool) -> Result<(), (String, String)> {
        let err = |key: &str, message: String| Err((key.to_string(), message));
        if needs_port && self.port.trim().is_empty() {
            return err(
                "port",
                "hardware.coils = \"serial\" needs a port path (e.g. \"/dev/ttyACM0\")".into(),
            );
        }
        if !(300..=4_000_000).contains(&self.baud) {
            return err(
                "baud",
                format!("must be between 300 and 4000000, got {}", self.baud),
            );
        }
        if !(1..=10_000).contains(&self.reply_timeout_ms) {
            return err(
                "reply_timeout_ms",
                format!(
                    "must be between 1 and 10000 ms, got {}",
                    self.reply_timeout_ms
                ),
            );
        }
        if !(1..=60_000).contains(&self.open_timeout_ms) {
            return err(
                "open_timeout_ms",
                format!(
                    "must be between 1 and 60000 ms, got {}",
                    self.open_timeout_ms
                ),
            );
        }
        if !(20..=60_000).contains(&self.firmware_watchdog_ms) {
            return err(
                "firmware_watchdog_ms",
                format!(
                    "must be between 20 and 60000 ms (the firmware's range), got {}",
                    self.firmware_watchdog_ms
                ),
            );
        }
        let watchdog_ms = u64::from(self.firmware_watchdog_ms);
        if self.heartbeat_ms == 0 || self.heartbeat_ms * 2 > watchdog_ms {
            return err(
                "heartbeat_ms",
                format!(
                    "must be positive and at most half of serial.firmware_watchdog_ms ({watchdog_ms}), got {}",
                    self.heartbeat_ms
                ),
            );
        }
        if self.reply_timeout_ms >= watchdog_ms {
            return err(
                "reply_timeout_ms",
                format!(
                    "must be shorter than serial.firmware_watchdog_ms ({watchdog_ms}), got {}",
                    self.reply_timeout_ms
                ),
            );
        }
        if !(1..=10).contains(&self.safe_off_attempts) {
            return err(
                "safe_off_attempts",
                format!("must be between 1 and 10, got {}", self.safe_off_attempts),
            );
        }
        Ok(())
    }
}

impl ControlConfig {
    /// Check every gain; errors name the key below `control.`.
    pub fn validate(&self) -> Result<(), (String, String)> {
        fn prefix(section: &'static str) -> impl Fn((String, String)) -> (String, String) {
            move |(key, message)| (format!("{section}.{key}"), message)
        }
        self.pi.validate().map_err(prefix("pi"))?;
        self.line.validate().map_err(prefix("line"))?;
        self.follower.validate().map_err(prefix("follower"))
    }

    /// The configured controller, with its goal idle.
    pub fn build_controller(&self) -> Box<dyn crate::control::Controller> {
        use crate::control::{ControllerKind, LineTracker, PathFollower, PiController};
        match self.controller {
            ControllerKind::Pi => Box::new(PiController::new(self.pi.clone())),
            ControllerKind::Line => Box::new(LineTracker::new(self.line.clone())),
            ControllerKind::Follower => Box::new(PathFollower::new(self.follower.clone())),
        }
    }
}

/// State estimation: the Kalman filter and the thesis's Luenberger observer (`server/vision`).
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct EstimatorConfig {
    /// Expected fluid drift velocity, stationary standard deviation per axis [um/s]. Default 15
    /// (PHYSICS.md, "Disturbances").
    pub drift_sigma_um_s: f64,
    /// Correlation time of that drift [s]. Default 3.
    pub drift_correlation_s: f64,
    /// Relative uncertainty of the force model (alpha, field map), as a fraction of the
    /// force-driven velocity. Default 0.2.
    pub force_uncertainty: f64,
    /// Measurements farther than this many standard deviations from the prediction are refused
    /// as outliers. Default 6.
    pub outlier_gate_sigma: f64,
    /// Luenberger observer: the two closed-loop poles in the z-plane (each in [0, 1)).
    /// Default [0.0, 0.5]: the velocity pole at the bead's own (practically 0: it follows the force
    /// within a tick), the position pole at 0.5. Slower velocity poles need gains of order
    /// 1 / (velocity time constant) and amplify the position noise a thousandfold.
    pub observer_poles: [f64; 2],
}

impl Default for EstimatorConfig {
    fn default() -> Self {
        EstimatorConfig {
            drift_sigma_um_s: 15.0,
            drift_correlation_s: 3.0,
            force_uncertainty: 0.2,
            outlier_gate_sigma: 6.0,
            observer_poles: [0.0, 0.5],
        }
    }
}

/// Marker-plate calibration of the camera (thesis appendix "Markers").
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct CalibrationConfig {
    /// Where the calibration is persisted and reloaded at start (TOML, relative to the config
    /// file). Default "../var/calibration.toml" (outside config/, whose files are all configurations). Without the file the nominal scale applies.
    pub file: String,
    /// Distance between the plate's centre dot and its neighbours [um]. Default 300.
    pub dot_spacing_um: f64,
    /// Diameter of the plate's dots [um]. Default 80.
    pub dot_diameter_um: f64,
    /// A click must land within this distance of a dot's centre [px]. Default 25.
    pub click_tolerance_px: f64,
    /// Also use the dots left of, above and below the centre when they are found (least squares
    /// over all found dots). Default true.
    pub use_all_dots: bool,
}

impl Default for CalibrationConfig {
    fn default() -> Self {
        CalibrationConfig {
            file: "../var/calibration.toml".to_string(),
            dot_spacing_um: 300.0,
            dot_diameter_um: 80.0,
            click_tolerance_px: 25.0,
            use_all_dots: true,
        }
    }
}

impl Config {
    /// Read, parse and validate a config file.
    pub fn load(path: &Path) -> Result<Config, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        let mut config = Config::parse(&text).map_err(|e| match e {
            ConfigError::Parse { message, .. } => ConfigError::Parse {
                path: path.to_path_buf(),
                message,
            },
            other => other,
        })?;
        config.base_dir = path
            .parent()
            .map(Path::to_path_buf)
            .unwrap_or_else(|| PathBuf::from("."));
        Ok(config)
    }

    /// Parse and validate TOML text. Relative paths resolve against the current directory.
    pub fn parse(text: &str) -> Result<Config, ConfigError> {
        let config: Config = toml::from_str(text).map_err(|e| ConfigError::Parse {
            path: PathBuf::from("<text>"),
            message: e.to_string(),
        })?;
        config.validate()?;
        Ok(config)
    }

    /// Resolve a path named in the config relative to the config file's directory.
    pub fn resolve(&self, path: &str) -> PathBuf {
        let p = Path::new(path);
        if p.is_absolute() {
            p.to_path_buf()
        } else {
            self.base_dir.join(p)
        }
    }

    /// Half the reservoir side [m].
    pub fn reservoir_half_width_m(&self) -> f64 {
        self.rig.reservoir_width_um * 0.5e-6
    }

    /// Check every value once, so the rest of the program can trust them.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let c = &self.coils;
        positive("rig.reservoir_width_um", self.rig.reservoir_width_um)?;
        positive("rig.reservoir_depth_um", self.rig.reservoir_depth_um)?;
        positive("coils.inner_diameter_mm", c.inner_diameter_mm)?;
        positive("coils.outer_diameter_mm", c.outer_diameter_mm)?;
        if c.outer_diameter_mm <= c.inner_diameter_mm {
            return Err(ConfigError::invalid(
                "coils.outer_diameter_mm",
                format!(
                    "must exceed coils.inner_diameter_mm ({}), got {}",
                    c.inner_diameter_mm, c.outer_diameter_mm
                ),
            ));
        }
        positive("coils.length_mm", c.length_mm)?;
        positive("coils.turns", c.turns)?;
        positive("coils.near_face_distance_mm", c.near_face_distance_mm)?;
        let half_width_mm = self.rig.reservoir_width_um * 0.5e-3;
        if c.near_face_distance_mm <= half_width_mm {
            return Err(ConfigError::invalid(
                "coils.near_face_distance_mm",
                format!(
                    "the coil face must lie outside the reservoir (half width {half_width_mm} mm), got {}",
                    c.near_face_distance_mm
                ),
            ));
        }
        // Neighbouring coils (at 90 degrees) must not intersect: the near corner of one winding
        // must clear the other's outer radius.
        if c.near_face_distance_mm < c.outer_diameter_mm * 0.5 {
            return Err(ConfigError::invalid(
                "coils.near_face_distance_mm",
                format!(
                    "neighbouring coils would intersect: must be at least the outer radius {} mm, got {}",
                    c.outer_diameter_mm * 0.5,
                    c.near_face_distance_mm
                ),
            ));
        }
        positive("coils.inductance_h", c.inductance_h)?;
        positive("coils.resistance_ohm", c.resistance_ohm)?;
        positive("coils.max_current_a", c.max_current_a)?;

        let f = &self.field;
        count_in("field.radial_filaments", f.radial_filaments, 1, 64)?;
        count_in("field.axial_filaments", f.axial_filaments, 1, 64)?;
        positive("field.grid_spacing_um", f.grid_spacing_um)?;
        if f.grid_spacing_um > self.rig.reservoir_width_um / 4.0 {
            return Err(ConfigError::invalid(
                "field.grid_spacing_um",
                format!(
                    "must be at most a quarter of the reservoir width ({} um), got {}",
                    self.rig.reservoir_width_um / 4.0,
                    f.grid_spacing_um
                ),
            ));
        }
        if f.model == FieldModelKind::Poly55 && f.poly55_file.trim().is_empty() {
            return Err(ConfigError::invalid(
                "field.poly55_file",
                "model = \"poly55\" needs a coefficient file (write one with `microsteer fit-field`)",
            ));
        }

        let p = &self.particle;
        positive("particle.diameter_um", p.diameter_um)?;
        positive("particle.density_kg_m3", p.density_kg_m3)?;
        positive("particle.alpha_a2_per_n", p.alpha_a2_per_n)?;
        positive(
            "particle.saturation_magnetization_a_per_m",
            p.saturation_magnetization_a_per_m,
        )?;

        let w = &self.water;
        positive("water.viscosity_pa_s", w.viscosity_pa_s)?;
        positive("water.density_kg_m3", w.density_kg_m3)?;
        positive("water.drag_factor", w.drag_factor)?;
        positive("water.temperature_k", w.temperature_k)?;
        non_negative("water.added_mass_coefficient", w.added_mass_coefficient)?;

        let cam = &self.camera;
        count_in("camera.width_px", cam.width_px as usize, 16, 16384)?;
        count_in("camera.height_px", cam.height_px as usize, 16, 16384)?;
        positive("camera.nominal_um_per_px", cam.nominal_um_per_px)?;

        let rate = self.control_loop.rate_hz;
        if !(rate.is_finite() && (0.1..=10_000.0).contains(&rate)) {
            return Err(ConfigError::invalid(
                "loop.rate_hz",
                format!("must be between 0.1 and 10000 Hz, got {rate}"),
            ));
        }

        let l = &self.control_loop;
        positive("loop.lost_track_limit_s", l.lost_track_limit_s)?;
        if !(l.overrun_factor.is_finite() && l.overrun_factor >= 1.0) {
            return Err(ConfigError::invalid(
                "loop.overrun_factor",
                format!("must be at least 1, got {}", l.overrun_factor),
            ));
        }
        count_in("loop.overrun_limit", l.overrun_limit as usize, 1, 10_000)?;
        positive("loop.stream_fps", l.stream_fps)?;
        count_in("loop.jpeg_quality", l.jpeg_quality as usize, 1, 100)?;
        count_in(
            "loop.detect_all_every",
            l.detect_all_every as usize,
            1,
            100_000,
        )?;
        let sv = &self.server;
        if sv.bind.parse::<std::net::SocketAddr>().is_err() {
            return Err(ConfigError::invalid(
                "server.bind",
                format!("must be an address like 127.0.0.1:8080, got {:?}", sv.bind),
            ));
        }
        if !sv.operator_token.is_empty()
            && (sv.operator_token.len() < 8
                || !sv
                    .operator_token
                    .chars()
                    .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_'))
        {
            return Err(ConfigError::invalid(
                "server.operator_token",
                "must be at least 8 characters of letters, digits, - or _ (it travels in a WebSocket subprotocol)",
            ));
        }
        positive("server.lease_timeout_s", sv.lease_timeout_s)?;
        count_in("server.max_waypoints", sv.max_waypoints, 1, 100_000)?;
        count_in("server.max_body_bytes", sv.max_body_bytes, 1024, 64 << 20)?;
        positive("server.telemetry_hz", sv.telemetry_hz)?;
        self.control
            .validate()
            .map_err(|(key, message)| ConfigError::invalid(&format!("control.{key}"), message))?;

        let s = &self.sim;
        positive("sim.max_substep_s", s.max_substep_s)?;
        finite("sim.start_x_um", s.start_x_um)?;
        finite("sim.start_y_um", s.start_y_um)?;
        let limit_um = self.rig.reservoir_width_um * 0.5 - p.diameter_um * 0.5;
        for (key, v) in [
            ("sim.start_x_um", s.start_x_um),
            ("sim.start_y_um", s.start_y_um),
        ] {
            if v.abs() > limit_um {
                return Err(ConfigError::invalid(
                    key,
                    format!("the bead must start inside the reservoir (|value| <= {limit_um} um), got {v}"),
                ));
            }
        }
        count_in("sim.extra_particles", s.extra_particles, 0, 64)?;
        positive("sim.extra_diameter_min_um", s.extra_diameter_min_um)?;
        positive("sim.extra_diameter_max_um", s.extra_diameter_max_um)?;
        if s.extra_diameter_max_um < s.extra_diameter_min_um {
            return Err(ConfigError::invalid(
                "sim.extra_diameter_max_um",
                format!(
                    "must be at least sim.extra_diameter_min_um ({}), got {}",
                    s.extra_diameter_min_um, s.extra_diameter_max_um
                ),
            ));
        }
        let d = &s.disturbances;
        non_negative("sim.disturbances.drift_sigma_um_s", d.drift_sigma_um_s)?;
        positive(
            "sim.disturbances.drift_correlation_s",
            d.drift_correlation_s,
        )?;

        let sc = &s.camera;
        positive("sim.camera.um_per_px", sc.um_per_px)?;
        finite("sim.camera.rotation_deg", sc.rotation_deg)?;
        finite("sim.camera.offset_x_px", sc.offset_x_px)?;
        finite("sim.camera.offset_y_px", sc.offset_y_px)?;
        in_range("sim.camera.background_dn", sc.background_dn, 1.0, 255.0)?;
        in_range(
            "sim.camera.particle_contrast",
            sc.particle_contrast,
            0.0,
            1.0,
        )?;
        positive("sim.camera.contrast_to_noise", sc.contrast_to_noise)?;
        in_range(
            "sim.camera.shot_noise_fraction",
            sc.shot_noise_fraction,
            0.0,
            1.0,
        )?;
        non_negative("sim.camera.blur_sigma_px", sc.blur_sigma_px)?;
        in_range(
            "sim.camera.lens_radius_fraction",
            sc.lens_radius_fraction,
            0.0,
            1.0,
        )?;
        in_range("sim.camera.lens_peak", sc.lens_peak, 0.0, 2.0)?;
        in_range(
            "sim.camera.illumination_gradient",
            sc.illumination_gradient,
            0.0,
            1.5,
        )?;
        finite(
            "sim.camera.illumination_gradient_deg",
            sc.illumination_gradient_deg,
        )?;
        in_range("sim.camera.vignetting", sc.vignetting, 0.0, 0.9)?;

        let m = &s.marker_plate;
        positive("sim.marker_plate.dot_spacing_um", m.dot_spacing_um)?;
        positive("sim.marker_plate.dot_diameter_um", m.dot_diameter_um)?;
        if m.dot_diameter_um >= m.dot_spacing_um {
            return Err(ConfigError::invalid(
                "sim.marker_plate.dot_diameter_um",
                format!(
                    "dots would touch: must be less than sim.marker_plate.dot_spacing_um ({}), got {}",
                    m.dot_spacing_um, m.dot_diameter_um
                ),
            ));
        }
        in_range("sim.marker_plate.dot_contrast", m.dot_contrast, 0.0, 1.0)?;

        let pl = &self.planning;
        count_in(
            "planning.grid_width_cells",
            pl.grid_width_cells as usize,
            2,
            1024,
        )?;
        count_in(
            "planning.grid_height_cells",
            pl.grid_height_cells as usize,
            2,
            768,
        )?;
        count_in("planning.max_weight", pl.max_weight as usize, 1, 255)?;
        count_in("planning.max_obstacles", pl.max_obstacles, 1, 1024)?;
        positive("planning.attraction", pl.attraction)?;
        non_negative("planning.repulsion", pl.repulsion)?;
        in_range(
            "planning.equilibrium_fraction",
            pl.equilibrium_fraction,
            0.0,
            1.0,
        )?;
        non_negative("planning.switch_radius_um", pl.switch_radius_um)?;
        non_negative("planning.arrival_radius_um", pl.arrival_radius_um)?;
        positive("planning.stuck_time_s", pl.stuck_time_s)?;
        non_negative("planning.stuck_distance_um", pl.stuck_distance_um)?;
        non_negative("planning.replan_distance_um", pl.replan_distance_um)?;
        positive("planning.replan_budget_ms", pl.replan_budget_ms)?;
        positive(
            "planning.throttled_replan_interval_s",
            pl.throttled_replan_interval_s,
        )?;
        let t = &self.tracker;
        count_in(
            "tracker.roi_half_width_px",
            t.roi_half_width_px as usize,
            8,
            512,
        )?;
        positive("tracker.min_diameter_um", t.min_diameter_um)?;
        positive("tracker.max_diameter_um", t.max_diameter_um)?;
        if t.max_diameter_um <= t.min_diameter_um {
            return Err(ConfigError::invalid(
                "tracker.max_diameter_um",
                format!(
                    "must exceed tracker.min_diameter_um ({}), got {}",
                    t.min_diameter_um, t.max_diameter_um
                ),
            ));
        }
        in_range(
            "tracker.threshold_depth_fraction",
            t.threshold_depth_fraction,
            0.02,
            0.95,
        )?;
        positive("tracker.max_error_px", t.max_error_px)?;
        positive("tracker.max_jump_px", t.max_jump_px)?;
        positive("tracker.recovery_radius_px", t.recovery_radius_px)?;
        count_in("tracker.thesis_erosions", t.thesis_erosions as usize, 0, 20)?;
        in_range(
            "tracker.thesis_area_tolerance",
            t.thesis_area_tolerance,
            0.01,
            10.0,
        )?;
        non_negative(
            "tracker.thesis_reference_area_px",
            t.thesis_reference_area_px,
        )?;
        positive("tracker.assignment_gate_px", t.assignment_gate_px)?;
        count_in(
            "tracker.max_missed_frames",
            t.max_missed_frames as usize,
            0,
            10_000,
        )?;

        let e = &self.estimator;
        non_negative("estimator.drift_sigma_um_s", e.drift_sigma_um_s)?;
        positive("estimator.drift_correlation_s", e.drift_correlation_s)?;
        non_negative("estimator.force_uncertainty", e.force_uncertainty)?;
        positive("estimator.outlier_gate_sigma", e.outlier_gate_sigma)?;
        for pole in e.observer_poles {
            if !(pole.is_finite() && (0.0..1.0).contains(&pole)) {
                return Err(ConfigError::invalid(
                    "estimator.observer_poles",
                    format!("each pole must lie in [0, 1) (inside the unit circle), got {pole}"),
                ));
            }
        }

        let k = &self.calibration;
        if k.file.trim().is_empty() {
            return Err(ConfigError::invalid(
                "calibration.file",
                "must name a file (the calibration is saved there and reloaded at start)",
            ));
        }
        positive("calibration.dot_spacing_um", k.dot_spacing_um)?;
        positive("calibration.dot_diameter_um", k.dot_diameter_um)?;
        if k.dot_diameter_um >= k.dot_spacing_um {
            return Err(ConfigError::invalid(
                "calibration.dot_diameter_um",
                format!(
                    "dots would touch: must be less than calibration.dot_spacing_um ({}), got {}",
                    k.dot_spacing_um, k.dot_diameter_um
                ),
            ));
        }
        positive("calibration.click_tolerance_px", k.click_tolerance_px)?;
        self.validate_hardware()
    }

    /// `[hardware]` and `[serial]`.
    fn validate_hardware(&self) -> Result<(), ConfigError> {
        if self.hardware.camera.trim().is_empty() {
            return Err(ConfigError::invalid(
                "hardware.camera",
                "must be \"sim\", a device index (\"0\"), a video file or a stream URL",
            ));
        }
        let serial_coils = self.hardware.coils == CoilBackend::Serial;
        self.serial
            .validate(serial_coils)
            .map_err(|(key, message)| ConfigError::invalid(&format!("serial.{key}"), message))?;
        if serial_coils {
            // The loop applies currents once per tick, and each apply keeps the firmware's
            // watchdog fed: a tick must come well within the watchdog period.
            let period_ms = 1000.0 / self.control_loop.rate_hz;
            let watchdog_ms = f64::from(self.serial.firmware_watchdog_ms);
            if 2.0 * period_ms > watchdog_ms {
                return Err(ConfigError::invalid(
                    "serial.firmware_watchdog_ms",
                    format!(
                        "must be at least two loop periods ({:.0} ms at loop.rate_hz = {}), got {watchdog_ms}",
                        2.0 * period_ms,
                        self.control_loop.rate_hz
                    ),
                ));
            }
        }
        Ok(())
    }
}

fn finite(key: &str, v: f64) -> Result<(), ConfigError> {
    if v.is_finite() {
        Ok(())
    } else {
        Err(ConfigError::invalid(
            key,
            format!("must be a finite number, got {v}"),
        ))
    }
}

fn positive(key: &str, v: f64) -> Result<(), ConfigError> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(ConfigError::invalid(
            key,
            format!("must be a positive number, got {v}"),
        ))
    }
}

fn non_negative(key: &str, v: f64) -> Result<(), ConfigError> {
    if v.is_finite() && v >= 0.0 {
        Ok(())
    } else {
        Err(ConfigError::invalid(
            key,
            format!("must be zero or positive, got {v}"),
        ))
    }
}

fn in_range(key: &str, v: f64, lo: f64, hi: f64) -> Result<(), ConfigError> {
    if v.is_finite() && (lo..=hi).contains(&v) {
        Ok(())
    } else {
        Err(ConfigError::invalid(
            key,
            format!("must be between {lo} and {hi}, got {v}"),
        ))
    }
}

fn count_in(key: &str, v: usize, lo: usize, hi: usize) -> Result<(), ConfigError> {
    if (lo..=hi).contains(&v) {
        Ok(())
    } else {
        Err(ConfigError::invalid(
            key,
            format!("must be between {lo} and {hi}, got {v}"),
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn empty_text_gives_the_defaults() {
        let c = Config::parse("").unwrap();
        assert_eq!(c, Config::default());
    }

    #[test]
    fn unknown_key_is_named() {
        let err = Config::parse("[coils]\nturnz = 3\n")
            .unwrap_err()
            .to_string();
        assert!(err.contains("turnz"), "{err}");
    }

    #[test]
    fn unknown_section_is_named() {
        let err = Config::parse("[coil]\nturns = 3\n")
            .unwrap_err()
            .to_string();
        assert!(err.contains("coil"), "{err}");
    }

    #[test]
    fn negative_value_names_the_key() {
        let err = Config::parse("[coils]\nlength_mm = -3\n")
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("coils.length_mm") && err.contains("-3"),
            "{err}"
        );
    }

    #[test]
    fn intersecting_coils_are_refused() {
        let err = Config::parse("[coils]\nnear_face_distance_mm = 12\n")
            .unwrap_err()
            .to_string();
        assert!(err.contains("near_face_distance_mm"), "{err}");
    }

    #[test]
    fn planning_keys_are_checked_by_name() {
        for (text, key) in [
            (
                "[planning]\ngrid_width_cells = 2000\n",
                "planning.grid_width_cells",
            ),
            (
                "[planning]\ngrid_height_cells = 1\n",
                "planning.grid_height_cells",
            ),
            ("[planning]\nmax_weight = 300\n", "planning.max_weight"),
            ("[planning]\nmax_obstacles = 0\n", "planning.max_obstacles"),
            ("[planning]\nattraction = -1\n", "planning.attraction"),
        ] {
            let err = Config::parse(text).unwrap_err().to_string();
            assert!(err.contains(key), "{err}");
        }
        let err = Config::parse("[planning]\nheuristic = \"astar\"\n")
            .unwrap_err()
            .to_string();
        assert!(err.contains("astar"), "{err}");
    }

    #[test]
    fn serial_keys_are_checked_by_name() {
        for (text, key) in [
            ("[hardware]\ncoils = \"serial\"\n", "serial.port"),
            ("[serial]\nbaud = 0\n", "serial.baud"),
            ("[serial]\nreply_timeout_ms = 0\n", "serial.reply_timeout_ms"),
            ("[serial]\nopen_timeout_ms = 0\n", "serial.open_timeout_ms"),
            ("[serial]\nfirmware_watchdog_ms = 5\n", "serial.firmware_watchdog_ms"),
            ("[serial]\nheartbeat_ms = 600\n", "serial.heartbeat_ms"),
            ("[serial]\nheartbeat_ms = 0\n", "serial.heartbeat_ms"),
            ("[serial]\nsafe_off_attempts = 0\n", "serial.safe_off_attempts"),
            ("[hardware]\ncamera = \" \"\n", "hardware.camera"),
            (
                "[hardware]\ncoils = \"serial\"\n[serial]\nport = \"/dev/ttyACM0\"\n[loop]\nrate_hz = 1.0\n",
                "serial.firmware_watchdog_ms",
            ),
        ] {
            let err = Config::parse(text).unwrap_err().to_string();
            assert!(err.contains(key), "{text}: {err}");
        }
        let err = Config::parse("[hardware]\ncoils = \"usb\"\n")
            .unwrap_err()
            .to_string();
        assert!(err.contains("usb"), "{err}");
        let ok =
            Config::parse("[hardware]\ncoils = \"serial\"\n[serial]\nport = \"/dev/ttyACM0\"\n");
        assert!(ok.is_ok(), "{ok:?}");
    }

    #[test]
    fn poly55_without_file_is_refused() {
        let err = Config::parse("[field]\nmodel = \"poly55\"\n")
            .unwrap_err()
            .to_string();
        assert!(err.contains("field.poly55_file"), "{err}");
    }
}
