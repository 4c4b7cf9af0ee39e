//! Configuration: TOML -> typed structs, validated once at load.
//!
//! Every field states its unit in its name and its default in its doc comment; the defaults are
//! the Keuning rig of `PHYSICS.md`. A file may leave out any key (the default applies), but a key
//! the program does not know is an error that names it, so a typo never silently falls back to a
//! default. `config/sim.toml` spells out every key with its default.
//!
//! The sections' structs live with the modules that use them (`physics`, `vision`, `control`,
//! `planning`, `geometry`; the loop, server, twin and hardware sections in this folder); each
//! checks itself, and [`Config::validate`] composes them and checks what spans sections. This
//! module depends on those modules, never the reverse.
//!
//! I/O: reading the file in [`Config::load`], the calibration file ([`calibration_file`]) and a
//! Poly55 coefficient file ([`compose::field_model`]).

pub mod calibration_file;
pub mod compose;
pub mod defaults;
pub mod genicam_config;
pub mod hardware_config;
pub mod loop_config;
pub mod server_config;
pub mod sim_config;
pub mod timing_file;

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::params::ParamError;

pub use crate::control::ControlConfig;
pub use crate::geometry::{CameraConfig, RigConfig};
pub use crate::physics::{CoilConfig, FieldConfig, FieldModelKind, ParticleConfig, WaterConfig};
pub use crate::planning::PlanningConfig;
pub use crate::recording::RecordingConfig;
pub use crate::vision::{CalibrationConfig, EstimatorConfig, TrackerConfig, TrackerMode};
pub use compose::{
    authority_map, coil_pivots_m, field_calibration_path, field_model, field_query_limits,
    force_model, load_field_calibration, nominal_field_model, plant, plant_draws,
    AuthorityMapError, PlantDraws, FIELD_CALIBRATION_FILE_NAME,
};
pub use defaults::{ConfigSource, DEFAULT_CONFIG_TOML};
pub use genicam_config::GenicamConfig;
pub use hardware_config::{CoilBackend, HardwareConfig, SerialConfig};
pub use loop_config::LoopConfig;
pub use server_config::ServerConfig;
pub use sim_config::{
    DisturbanceConfig, FloorConfig, MarkerPlateConfig, PlantMismatchConfig, SimCameraConfig,
    SimConfig, SimTimingConfig, ThermalConfig,
};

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

/// A section's [`ParamError`] as a [`ConfigError`] naming the key with its section.
fn section(name: &str) -> impl Fn(ParamError) -> ConfigError + '_ {
    move |e| {
        let e = e.within(name);
        ConfigError::Invalid {
            key: e.key,
            message: e.message,
        }
    }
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
    /// Online force-gain identification (issue 26).
    pub identification: crate::control::IdentificationConfig,
    pub calibration: CalibrationConfig,
    pub server: ServerConfig,
    pub recording: RecordingConfig,
    pub hardware: HardwareConfig,
    pub serial: SerialConfig,
    pub genicam: GenicamConfig,
    /// Directory the config file was read from; relative paths inside it resolve against this.
    #[serde(skip)]
    pub base_dir: PathBuf,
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

    /// Check every value once, so the rest of the program can trust them: each section by its
    /// own `validate`, then what depends on more than one section.
    pub fn validate(&self) -> Result<(), ConfigError> {
        self.rig.validate().map_err(section("rig"))?;
        self.coils.validate().map_err(section("coils"))?;
        let half_width_mm = self.rig.reservoir_width_um * 0.5e-3;
        if self.coils.near_face_distance_mm <= half_width_mm {
            return Err(ConfigError::invalid(
                "coils.near_face_distance_mm",
                format!(
                    "the coil face must lie outside the reservoir (half width {half_width_mm} mm), got {}",
                    self.coils.near_face_distance_mm
                ),
            ));
        }
        self.field.validate().map_err(section("field"))?;
        if self.field.grid_spacing_um > self.rig.reservoir_width_um / 4.0 {
            return Err(ConfigError::invalid(
                "field.grid_spacing_um",
                format!(
                    "must be at most a quarter of the reservoir width ({} um), got {}",
                    self.rig.reservoir_width_um / 4.0,
                    self.field.grid_spacing_um
                ),
            ));
        }
        self.particle.validate().map_err(section("particle"))?;
        self.water.validate().map_err(section("water"))?;
        self.camera.validate().map_err(section("camera"))?;
        self.control_loop.validate().map_err(section("loop"))?;
        self.server.validate().map_err(section("server"))?;
        self.recording.validate().map_err(section("recording"))?;
        self.control.validate().map_err(section("control"))?;
        if self.control.pi_current.full_scale_a > self.coils.max_current_a {
            return Err(ConfigError::invalid(
                "control.pi_current.full_scale_a",
                format!(
                    "must be at most coils.max_current_a ({} A), got {}",
                    self.coils.max_current_a, self.control.pi_current.full_scale_a
                ),
            ));
        }
        self.sim.validate().map_err(section("sim"))?;
        let limit_um = self.rig.reservoir_width_um * 0.5 - self.particle.diameter_um * 0.5;
        for (key, v) in [
            ("sim.start_x_um", self.sim.start_x_um),
            ("sim.start_y_um", self.sim.start_y_um),
        ] {
            if v.abs() > limit_um {
                return Err(ConfigError::invalid(
                    key,
                    format!("the bead must start inside the reservoir (|value| <= {limit_um} um), got {v}"),
                ));
            }
        }
        self.planning.validate().map_err(section("planning"))?;
        self.tracker.validate().map_err(section("tracker"))?;
        self.estimator.validate().map_err(section("estimator"))?;
        self.identification
            .validate()
            .map_err(section("identification"))?;
        self.calibration
            .validate()
            .map_err(section("calibration"))?;
        self.validate_hardware()
    }

    /// `[hardware]` and `[serial]`.
    fn validate_hardware(&self) -> Result<(), ConfigError> {
        if self.hardware.camera.trim().is_empty() {
            return Err(ConfigError::invalid(
                "hardware.camera",
                "must be \"sim\", \"genicam\", a device index (\"0\"), a video file or a stream URL",
            ));
        }
        if self.hardware.camera.trim() == crate::config::hardware_config::GENICAM_CAMERA {
            let image = (self.camera.width_px, self.camera.height_px);
            self.genicam.validate(image).map_err(section("genicam"))?;
        }
        let serial_coils = self.hardware.coils == CoilBackend::Serial;
        self.serial
            .validate(serial_coils)
            .map_err(section("serial"))?;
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
            // A stalled camera must be caught by the loop before the firmware's watchdog.
            let deadline_ms = self.control_loop.frame_deadline_ms as f64;
            if period_ms + deadline_ms >= watchdog_ms {
                return Err(ConfigError::invalid(
                    "loop.frame_deadline_ms",
                    format!(
                        "one loop period ({period_ms:.0} ms) plus this must stay below serial.firmware_watchdog_ms ({watchdog_ms} ms) with serial coils, got {deadline_ms}"
                    ),
                ));
            }
        }
        Ok(())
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
    fn the_frame_deadline_must_fit_between_the_period_and_the_firmware_watchdog() {
        let err = Config::parse("[loop]\nframe_deadline_ms = 0\n")
            .unwrap_err()
            .to_string();
        assert!(err.contains("loop.frame_deadline_ms"), "{err}");
        let serial = "[hardware]\ncamera = \"0\"\ncoils = \"serial\"\n[serial]\nport = \"/dev/ttyACM0\"\nfirmware_watchdog_ms = 400\nheartbeat_ms = 100\nreply_timeout_ms = 200\n";
        let err = Config::parse(serial).unwrap_err().to_string();
        assert!(err.contains("loop.frame_deadline_ms"), "{err}");
        assert!(err.contains("400"), "{err}");
        Config::parse(&format!("{serial}[loop]\nframe_deadline_ms = 300\n")).unwrap();
        // At a slow loop rate the deadline counts past the longer period.
        Config::parse("[loop]\nrate_hz = 0.5\nframe_deadline_ms = 100\n").unwrap();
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
