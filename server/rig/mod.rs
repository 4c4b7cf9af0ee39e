//! The hardware seams and their backends.
//!
//! The control loop sees the rig only through three object-safe traits: a [`Camera`] that
//! delivers frames, a [`CoilDriver`] that applies currents, and a [`Clock`]. The digital twin in
//! [`sim`] implements the first two over one simulated world, so the real tracker and controllers
//! run on rendered frames unchanged.
//!
//! Recorded or live frames come from [`opencv_camera::OpencvCamera`] (device, video file,
//! stream URL) and [`image_folder_camera::ImageFolderCamera`] (a folder of images); GenICam
//! cameras (GigE Vision, USB3 Vision) from `genicam_camera::GenicamCamera` through Aravis (the
//! `genicam` feature, on by default).
//!
//! Real coils are driven by [`serial_coils::SerialCoils`]: an Arduino firmware (`firmware/`) on a
//! serial port.
//!
//! [`build()`] makes the rig `[hardware]` asks for.
//!
//! Errors carry a [`RigErrorKind`] the loop can act on without knowing the backend.

pub mod build;
pub mod camera_deadline;
pub mod clock;
#[cfg(feature = "genicam")]
pub mod genicam_camera;
#[cfg(feature = "genicam")]
pub mod genicam_fake;
pub mod image_file;
pub mod image_folder_camera;
pub mod opencv_camera;
pub mod serial_coils;
pub mod sim;

pub use build::{build, build_twin, build_with_clock, BuildError, Rig, RigKind};
pub use clock::{Clock, VirtualClock, WallClock};

use crate::frame::Frame;
use crate::physics::{CurrentLimitError, Currents};

/// What only the digital twin can do, for the loop: show the marker plate instead of the beads,
/// inject faults, and report the ground truth (simulated) beside the estimate.
pub trait TwinExtras: Send {
    fn set_scene(&self, scene: sim::Scene);
    fn set_faults(&self, faults: sim::SimFaults);
    /// Every bead's true state (simulated).
    fn truth(&self) -> Vec<sim::BeadTruth>;
}

/// What kind of failure, for the loop's fault handling.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum RigErrorKind {
    /// Nothing arrived in time.
    Timeout,
    /// The device is gone or was never there.
    Disconnected,
    /// The device answered something unexpected.
    Protocol,
    /// A command beyond a safe limit was refused.
    Limit,
}

#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum RigError {
    #[error("{device}: nothing arrived within {waited_ms} ms")]
    Timeout { device: String, waited_ms: u64 },
    #[error("{device}: disconnected: {reason}")]
    Disconnected { device: String, reason: String },
    #[error("{device}: protocol error: {message}")]
    Protocol { device: String, message: String },
    /// A current that is not finite or beyond the limit ([`Currents::check_limit`]).
    #[error(transparent)]
    CurrentLimit(#[from] CurrentLimitError),
    #[error("{device}: the firmware's current limit {firmware_limit_a} A exceeds the configured coils.max_current_a of {configured_limit_a} A")]
    FirmwareLimit {
        device: String,
        firmware_limit_a: f64,
        configured_limit_a: f64,
    },
    #[error(
        "{device}: the firmware zeroed the coils after {watchdog_ms} ms without a valid command"
    )]
    WatchdogTripped { device: String, watchdog_ms: u64 },
    #[error("{device}: the firmware restarted (reset or power loss); the coils are off")]
    FirmwareRestarted { device: String },
    /// The safety gate is tripped (an emergency stop): only zero passes until reset.
    #[error("the safety gate is tripped ({reason}): only zero currents pass until reset")]
    Stopped { reason: String },
}

impl RigError {
    pub fn kind(&self) -> RigErrorKind {
        match self {
            RigError::Timeout { .. } => RigErrorKind::Timeout,
            RigError::Disconnected { .. } => RigErrorKind::Disconnected,
            RigError::Protocol { .. } => RigErrorKind::Protocol,
            RigError::CurrentLimit { .. } => RigErrorKind::Limit,
            RigError::FirmwareLimit { .. } => RigErrorKind::Limit,
            RigError::WatchdogTripped { .. } => RigErrorKind::Timeout,
            RigError::FirmwareRestarted { .. } => RigErrorKind::Disconnected,
            RigError::Stopped { .. } => RigErrorKind::Limit,
        }
    }
}

/// A source of frames. `next_frame` blocks until the next frame is exposed (a real camera) or
/// until the clock says it is due (the twin).
pub trait Camera: Send {
    fn next_frame(&mut self) -> Result<Frame, RigError>;
}

/// Four coil current sources.
pub trait CoilDriver: Send {
    /// Command the four currents [A]. Values that are not finite or exceed the driver's limit
    /// are refused with [`RigError::CurrentLimit`], never clipped, and change nothing.
    fn apply(&mut self, currents: &Currents) -> Result<(), RigError>;

    /// Zero every coil. Called on every fault and exit path; must not fail silently.
    fn safe_off(&mut self) -> Result<(), RigError>;
}

/// Refuse currents that are not finite or exceed `limit_a` (shared by every driver).
pub fn check_currents(currents: &Currents, limit_a: f64) -> Result<(), RigError> {
    Ok(currents.check_limit(limit_a)?)
}
