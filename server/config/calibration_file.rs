//! The calibration file: where it is, reading it at start, writing it when an operator accepts a
//! calibration. File I/O lives here, at the edge, not in `vision` (which turns a calibration
//! into text and back).

use std::path::{Path, PathBuf};

use super::Config;
use crate::geometry::PixelTransform;
use crate::vision::marker_calibration::{
    from_toml_text, to_toml_text, CalibrationError, MarkerCalibration, TransformSource,
};

/// The path of the calibration file for `config`: `calibration.file` (relative to the config
/// file), else `calibration.toml` in the data directory ([`Config::data_dir`]: the XDG data home
/// unless `recording.data_dir` names one).
pub fn calibration_path(config: &Config) -> PathBuf {
    if config.calibration.file.trim().is_empty() {
        config
            .data_dir()
            .join(super::defaults::CALIBRATION_FILE_NAME)
    } else {
        config.resolve(&config.calibration.file)
    }
}

fn file_error(path: &Path, message: impl Into<String>) -> CalibrationError {
    CalibrationError::File {
        path: path.to_path_buf(),
        message: message.into(),
    }
}

/// Save `calibration` as TOML at `path`, creating its folder.
pub fn save(path: &Path, calibration: &MarkerCalibration) -> Result<(), CalibrationError> {
    let text = to_toml_text(calibration).map_err(|e| file_error(path, e))?;
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|e| file_error(path, e.to_string()))?;
    }
    std::fs::write(path, text).map_err(|e| file_error(path, e.to_string()))
}

/// Read a calibration file.
pub fn load(path: &Path) -> Result<MarkerCalibration, CalibrationError> {
    let text = std::fs::read_to_string(path).map_err(|e| file_error(path, e.to_string()))?;
    from_toml_text(&text).map_err(|e| file_error(path, e))
}

/// The transform to use at start: the calibration file if there is one, else the nominal
/// scale centred in the image. A file that exists but cannot be read is an error, never
/// silently replaced by the nominal transform.
pub fn load_transform(
    config: &Config,
) -> Result<(PixelTransform, TransformSource), CalibrationError> {
    let path = calibration_path(config);
    if path.exists() {
        Ok((load(&path)?.transform, TransformSource::Calibrated(path)))
    } else {
        let c = &config.camera;
        Ok((
            PixelTransform::centred(c.width_px, c.height_px, c.nominal_um_per_px),
            TransformSource::Nominal,
        ))
    }
}
