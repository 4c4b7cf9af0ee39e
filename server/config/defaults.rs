//! The default configuration compiled into the binary, and the XDG directories a rig's files go
//! to when the configuration names no path.
//!
//! The release binary starts anywhere: without `--config` it runs on [`DEFAULT_CONFIG_TOML`],
//! which is `config/sim.toml` as it was when the binary was built (the file spells out every
//! default, and a test checks that it parses to [`Config::default`]), and
//! `microsteer config --print-default` writes that text back out to start a file of one's own.
//!
//! Where files go when no path is configured (XDG Base Directory specification):
//! - the data directory (`recording.data_dir = ""`): `$XDG_DATA_HOME/microsteer`, else
//!   `~/.local/share/microsteer`;
//! - the calibration file (`calibration.file = ""`): `calibration.toml` in that data directory,
//!   so a rig's runs and its camera calibration stay together (and `serve --data-dir` moves both).

use std::path::{Path, PathBuf};

use super::{Config, ConfigError};

/// `config/sim.toml`, compiled in.
pub const DEFAULT_CONFIG_TOML: &str = include_str!("../../config/sim.toml");

/// Where the configuration in use came from: said in `serve`'s first log line and by `doctor`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum ConfigSource {
    /// A file the user named with `--config`.
    File(PathBuf),
    /// The default compiled into the binary ([`DEFAULT_CONFIG_TOML`]).
    BuiltIn,
}

impl std::fmt::Display for ConfigSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ConfigSource::File(path) => write!(f, "the config file {}", path.display()),
            ConfigSource::BuiltIn => f.write_str(
                "the built-in default configuration (config/sim.toml as compiled in; no --config given)",
            ),
        }
    }
}

/// The calibration file's name in the data directory when `calibration.file` is empty.
pub const CALIBRATION_FILE_NAME: &str = "calibration.toml";

impl Config {
    /// The compiled-in default configuration. Relative paths in it (there are none by default)
    /// resolve against the current directory.
    pub fn built_in() -> Config {
        let mut config = Config::parse(DEFAULT_CONFIG_TOML)
            .expect("config/sim.toml, compiled in, parses (tests/config.rs checks it)");
        config.base_dir = PathBuf::from(".");
        config
    }

    /// The file at `path` when one is given, else the compiled-in default; with where it came
    /// from.
    pub fn load_or_built_in(path: Option<&Path>) -> Result<(Config, ConfigSource), ConfigError> {
        match path {
            Some(path) => Ok((Config::load(path)?, ConfigSource::File(path.to_path_buf()))),
            None => Ok((Config::built_in(), ConfigSource::BuiltIn)),
        }
    }

    /// The data directory: `recording.data_dir` (relative to the config file), else
    /// [`xdg_data_home`].
    pub fn data_dir(&self) -> PathBuf {
        if self.recording.data_dir.trim().is_empty() {
            xdg_data_home()
        } else {
            self.resolve(&self.recording.data_dir)
        }
    }
}

/// `$XDG_DATA_HOME/microsteer`, else `~/.local/share/microsteer` (the XDG default), else
/// `./microsteer-data` when there is no home directory at all. The specification ignores a
/// relative `XDG_DATA_HOME`, and so does this.
pub fn xdg_data_home() -> PathBuf {
    let absolute = |v: std::ffi::OsString| {
        let p = PathBuf::from(v);
        p.is_absolute().then_some(p)
    };
    if let Some(base) = std::env::var_os("XDG_DATA_HOME").and_then(absolute) {
        return base.join("microsteer");
    }
    match std::env::var_os("HOME").and_then(absolute) {
        Some(home) => home.join(".local").join("share").join("microsteer"),
        None => PathBuf::from("microsteer-data"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_compiled_in_default_is_the_code_default() {
        let mut c = Config::built_in();
        c.base_dir = PathBuf::new();
        assert_eq!(c, Config::default());
    }

    #[test]
    fn without_a_path_the_data_directory_and_the_calibration_go_to_the_data_home() {
        let c = Config::built_in();
        assert_eq!(c.data_dir(), xdg_data_home());
        assert_eq!(
            crate::config::calibration_file::calibration_path(&c),
            xdg_data_home().join(CALIBRATION_FILE_NAME)
        );
        let mut moved = c.clone();
        moved.recording.data_dir = "/srv/rig1".into();
        assert_eq!(
            crate::config::calibration_file::calibration_path(&moved),
            Path::new("/srv/rig1").join(CALIBRATION_FILE_NAME)
        );
        moved.calibration.file = "cal/camera.toml".into();
        moved.base_dir = PathBuf::from("/etc/microsteer");
        assert_eq!(
            crate::config::calibration_file::calibration_path(&moved),
            Path::new("/etc/microsteer/cal/camera.toml")
        );
    }
}
