//! The identified timing (issue 26, item 2): saved beside the camera calibration (in the data
//! directory, or `identification.timing_file`) when a timing identification succeeds, loaded at
//! start. File I/O lives here, at the edge.
//!
//! The delay holds for the loop rate it was measured at (a delay of one frame is another
//! delay at another rate): a file measured at another `loop.rate_hz` is not applied, and the
//! start says so.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::Config;

/// The file's name, beside `calibration.toml`.
pub const TIMING_FILE_NAME: &str = "timing.toml";

/// What a timing identification found.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SavedTiming {
    /// Exposure-to-actuation delay [s].
    pub actuation_delay_s: f64,
    /// Its 95 % interval [s].
    pub delay_interval_s: [f64; 2],
    /// The exposure [s]: identified when `exposure_identified`, else the configured one then.
    pub exposure_s: f64,
    pub exposure_identified: bool,
    /// The loop rate it was measured at [Hz].
    pub rate_hz: f64,
    /// When [Unix s].
    pub identified_unix_s: f64,
}

impl SavedTiming {
    /// What a timing identification at `rate_hz` found, stamped now.
    pub fn identified_now(
        actuation_delay_s: f64,
        delay_interval_s: [f64; 2],
        exposure_s: f64,
        exposure_identified: bool,
        rate_hz: f64,
    ) -> SavedTiming {
        SavedTiming {
            actuation_delay_s,
            delay_interval_s,
            exposure_s,
            exposure_identified,
            rate_hz,
            identified_unix_s: std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0.0, |d| d.as_secs_f64()),
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum TimingFileError {
    #[error("timing file {path}: {message}")]
    File { path: PathBuf, message: String },
}

fn file_error(path: &Path, message: impl Into<String>) -> TimingFileError {
    TimingFileError::File {
        path: path.to_path_buf(),
        message: message.into(),
    }
}

/// `identification.timing_file` (relative to the config file), else `timing.toml` in the data
/// directory, where `calibration.toml` is by default.
pub fn timing_path(config: &Config) -> PathBuf {
    if config.identification.timing_file.trim().is_empty() {
        config.data_dir().join(TIMING_FILE_NAME)
    } else {
        config.resolve(&config.identification.timing_file)
    }
}

pub fn save(path: &Path, timing: &SavedTiming) -> Result<(), TimingFileError> {
    let body = toml::to_string(timing).map_err(|e| file_error(path, e.to_string()))?;
    let text = format!("# Written by microsteer's timing identification (POST /api/v1/identify {{\"what\": \"timing\"}}).\n{body}");
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|e| file_error(path, e.to_string()))?;
    }
    // Written aside and renamed: a reader (the next start) sees the old file or the new one.
    let aside = path.with_extension("toml.part");
    std::fs::write(&aside, text).map_err(|e| file_error(path, e.to_string()))?;
    std::fs::rename(&aside, path).map_err(|e| file_error(path, e.to_string()))
}

pub fn load(path: &Path) -> Result<SavedTiming, TimingFileError> {
    let text = std::fs::read_to_string(path).map_err(|e| file_error(path, e.to_string()))?;
    let t: SavedTiming = toml::from_str(&text).map_err(|e| file_error(path, e.to_string()))?;
    let ok = t.actuation_delay_s.is_finite()
        && (0.0..=1.0).contains(&t.actuation_delay_s)
        && t.exposure_s.is_finite()
        && (0.0..=1.0).contains(&t.exposure_s)
        && t.rate_hz.is_finite()
        && t.rate_hz > 0.0;
    if !ok {
        return Err(file_error(
            path,
            "actuation_delay_s and exposure_s must be in [0, 1] s and rate_hz positive",
        ));
    }
    Ok(t)
}

/// The saved timing to apply at start for `config`, if there is a file: `Ok(None)` without
/// one, `Err` for a file that cannot be read (never silently ignored), and `Ok(None)` with a
/// warning for one measured at another loop rate.
pub fn load_for_start(config: &Config) -> Result<Option<SavedTiming>, TimingFileError> {
    let path = timing_path(config);
    if !path.exists() {
        return Ok(None);
    }
    let t = load(&path)?;
    let rate = config.control_loop.rate_hz;
    if (t.rate_hz - rate).abs() > 1e-6 * rate {
        tracing::warn!(
            path = %path.display(),
            measured_at_hz = t.rate_hz,
            rate_hz = rate,
            "the saved timing was measured at another loop rate: not applied; identify it again"
        );
        return Ok(None);
    }
    Ok(Some(t))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn saves_and_loads_and_refuses_bad_values() {
        let dir = std::env::temp_dir().join(format!("microsteer-timing-{}", std::process::id()));
        let path = dir.join(TIMING_FILE_NAME);
        let t = SavedTiming {
            actuation_delay_s: 0.0383,
            delay_interval_s: [0.0378, 0.0388],
            exposure_s: 0.01,
            exposure_identified: false,
            rate_hz: 30.0,
            identified_unix_s: 1.8e9,
        };
        save(&path, &t).unwrap();
        assert_eq!(load(&path).unwrap(), t);
        std::fs::write(&path, "actuation_delay_s = -1.0\n").unwrap();
        assert!(load(&path).is_err());
        let _ = std::fs::remove_dir_all(&dir);
    }
}
