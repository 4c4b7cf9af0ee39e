//! `[hardware]` and `[serial]`: which camera and coil driver a real rig uses, and the serial
//! link to the coil firmware.

use serde::{Deserialize, Serialize};

use crate::params::ParamError;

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
    /// `"sim"` (default: the twin's camera), `"genicam"` (a GigE Vision or USB3 Vision camera
    /// through Aravis, set up by `[genicam]`), or what OpenCV opens: a device index (`"0"` is
    /// `/dev/video0`), a video file or a stream URL.
    pub camera: String,
}

/// `hardware.camera` for a GenICam camera through Aravis.
pub const GENICAM_CAMERA: &str = "genicam";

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
    pub fn validate(&self, needs_port: bool) -> Result<(), ParamError> {
        let err = |key: &str, message: String| Err(ParamError::new(key, message));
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
