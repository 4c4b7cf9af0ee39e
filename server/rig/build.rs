//! The rig `[hardware]` asks for, built in one place for `serve`, the tests and the experiments:
//! the digital twin (default), a camera (through OpenCV, or a GenICam camera through Aravis)
//! with the coil firmware on a serial port, or a dry run (a real camera with the twin's coils:
//! tracking a live feed, nothing driven).

use crate::config::{CoilBackend, Config};
use crate::physics::FieldModelError;
use crate::rig::opencv_camera::{OpencvCamera, VideoSource};
use crate::rig::serial_coils::SerialCoils;
use crate::rig::sim::{SimHandle, SimRig};
use crate::rig::{Camera, Clock, CoilDriver, RigError, TwinExtras, WallClock};

/// The hardware the loop owns.
pub struct Rig {
    pub camera: Box<dyn Camera>,
    pub coils: Box<dyn CoilDriver>,
    /// What only the twin can do (the marker-plate scene, fault injection, ground truth);
    /// `None` on a real rig.
    pub sim: Option<Box<dyn TwinExtras>>,
}

/// Which rig [`build`] makes of a configuration.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RigKind {
    /// The digital twin: simulated camera and coils.
    Twin,
    /// A real camera and the coil firmware.
    Real,
    /// A real camera with the twin's coils: nothing is driven.
    DryRun,
}

impl RigKind {
    /// The rig `hardware` asks for; the twin's camera with real coils is refused (it cannot see
    /// a real bead).
    pub fn of(hardware: &crate::config::HardwareConfig) -> Result<RigKind, BuildError> {
        match (hardware.camera.trim() != "sim", hardware.coils) {
            (false, CoilBackend::Sim) => Ok(RigKind::Twin),
            (false, CoilBackend::Serial) => Err(BuildError::SerialCoilsNeedCamera),
            (true, CoilBackend::Serial) => Ok(RigKind::Real),
            (true, CoilBackend::Sim) => Ok(RigKind::DryRun),
        }
    }
}

impl std::fmt::Display for RigKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            RigKind::Twin => "the digital twin (simulated rig)",
            RigKind::Real => "the real rig (camera and coils)",
            RigKind::DryRun => "a live camera with simulated coils (dry run: nothing is driven)",
        })
    }
}

/// Why the rig could not be built.
#[derive(Debug, thiserror::Error)]
pub enum BuildError {
    #[error("hardware.coils = \"serial\" needs a real camera: set hardware.camera to a device index, video file or URL")]
    SerialCoilsNeedCamera,
    /// The twin's field model could not be built (e.g. a missing `field.poly55_file`).
    #[error("{0}")]
    Twin(#[from] FieldModelError),
    #[error("hardware.camera: {0}")]
    Camera(RigError),
    /// A `[genicam]` setting the camera refuses, or `[camera]`'s size that its image does not
    /// have; `key` names it.
    #[error("{key}: {message}")]
    CameraSetting { key: String, message: String },
    /// `hardware.camera = "genicam"` in a binary built without the `genicam` feature.
    #[error("hardware.camera = \"genicam\": this microsteer was built without GenICam support (build with the default features, which need libaravis-dev: `make build`)")]
    GenicamNotBuilt,
    #[error("serial coils: {0}")]
    SerialCoils(RigError),
}

impl BuildError {
    /// Whether the configuration itself is at fault (as opposed to a device that is absent or
    /// does not answer): the CLI exits with status 2 for these.
    pub fn is_config_error(&self) -> bool {
        matches!(
            self,
            BuildError::SerialCoilsNeedCamera
                | BuildError::Twin(_)
                | BuildError::CameraSetting { .. }
                | BuildError::GenicamNotBuilt
        )
    }
}

/// The rig `config.hardware` asks for; the twin's camera paces itself by the wall clock.
pub fn build(config: &Config) -> Result<Rig, BuildError> {
    build_with_clock(config, Box::new(WallClock::new()))
}

/// As [`build`], with the clock the twin's camera waits on (a [`crate::rig::VirtualClock`] runs
/// as fast as the loop can; a real camera keeps its own time and ignores it).
pub fn build_with_clock(config: &Config, clock: Box<dyn Clock>) -> Result<Rig, BuildError> {
    let kind = RigKind::of(&config.hardware)?;
    if kind == RigKind::Twin {
        return Ok(build_twin(config, clock)?.0);
    }
    let camera = open_camera(config)?;
    let coils: Box<dyn CoilDriver> = match kind {
        RigKind::Real => {
            Box::new(SerialCoils::from_config(config).map_err(BuildError::SerialCoils)?)
        }
        _ => Box::new(SimRig::new(config)?.coils()),
    };
    Ok(Rig {
        camera,
        coils,
        sim: None,
    })
}

/// The real camera `hardware.camera` names: a GenICam camera, or what OpenCV opens.
pub fn open_camera(config: &Config) -> Result<Box<dyn Camera>, BuildError> {
    let options = crate::rig::opencv_camera::CaptureOptions::default();
    if config.hardware.camera.trim() == crate::config::hardware_config::GENICAM_CAMERA {
        #[cfg(feature = "genicam")]
        return Ok(Box::new(open_genicam(config)?));
        #[cfg(not(feature = "genicam"))]
        return Err(BuildError::GenicamNotBuilt);
    }
    let source = VideoSource::parse(&config.hardware.camera);
    let camera = OpencvCamera::open(source, options).map_err(BuildError::Camera)?;
    Ok(Box::new(camera))
}

/// The GenICam camera `[genicam]` describes, set up (`hardware.camera = "genicam"`).
#[cfg(feature = "genicam")]
pub fn open_genicam(
    config: &Config,
) -> Result<crate::rig::genicam_camera::GenicamCamera, BuildError> {
    use crate::rig::genicam_camera::{GenicamCamera, GenicamError};
    let options = crate::rig::opencv_camera::CaptureOptions::default();
    GenicamCamera::open(
        &config.genicam,
        config.control_loop.rate_hz,
        (config.camera.width_px, config.camera.height_px),
        std::time::Duration::from_millis(options.frame_timeout_ms),
    )
    .map_err(|e| match e {
        GenicamError::Setting { key, message } => BuildError::CameraSetting { key, message },
        GenicamError::Rig(e) => BuildError::Camera(e),
    })
}

/// The digital twin as a rig, and the handle to its world (for tests and experiments that place
/// beads or read the truth), whatever `[hardware]` says.
pub fn build_twin(config: &Config, clock: Box<dyn Clock>) -> Result<(Rig, SimHandle), BuildError> {
    let twin = SimRig::new(config)?;
    let handle = twin.handle();
    let rig = Rig {
        camera: Box::new(twin.camera(clock)),
        coils: Box::new(twin.coils()),
        sim: Some(Box::new(handle.clone())),
    };
    Ok((rig, handle))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_default_config_builds_the_twin() {
        let config = Config::default();
        assert_eq!(RigKind::of(&config.hardware).unwrap(), RigKind::Twin);
        let rig = build_with_clock(&config, Box::new(crate::rig::VirtualClock::new())).unwrap();
        assert!(rig.sim.is_some());
    }

    #[test]
    fn real_coils_behind_the_twins_camera_are_refused_by_name() {
        let mut config = Config::default();
        config.hardware.coils = CoilBackend::Serial;
        let e = build(&config).err().expect("refused");
        assert!(e.is_config_error());
        assert!(e.to_string().contains("hardware.camera"), "{e}");
    }
}
