//! The subcommands of `microsteer`, one file each: a clap `Args` struct and its `run`. The only
//! place besides `main.rs` where `anyhow` is used; everything below it returns typed errors.

pub mod allocate;
pub mod authority;
pub mod calibrate;
pub mod coils;
pub mod config;
pub mod doctor;
pub mod field;
pub mod fit_field;
pub mod identify;
pub mod log_writer;
pub mod parse;
pub mod plan;
pub mod render;
pub mod reproduce;
pub mod serve;
pub mod simulate;
pub mod stop_signals;
pub mod track;

use std::path::Path;

use microsteer::config::Config;

/// Input that the user must fix: exit status 2.
#[derive(Debug)]
pub struct UsageError(pub String);

impl std::fmt::Display for UsageError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for UsageError {}

/// A [`UsageError`] as an `anyhow::Error`.
pub fn usage(message: impl Into<String>) -> anyhow::Error {
    UsageError(message.into()).into()
}

/// The configuration file `--config` names, else the built-in default; a file that does not
/// load is the user's to fix.
pub fn load_config(path: Option<&Path>) -> anyhow::Result<Config> {
    Ok(load_config_from(path)?.0)
}

/// As [`load_config`], with where the configuration came from.
pub fn load_config_from(
    path: Option<&Path>,
) -> anyhow::Result<(Config, microsteer::config::ConfigSource)> {
    Config::load_or_built_in(path).map_err(|e| usage(e.to_string()))
}

/// Refuse a point that is not a finite position inside the reservoir.
pub fn check_point(config: &Config, x_um: f64, y_um: f64) -> anyhow::Result<()> {
    microsteer::geometry::check_in_reservoir("point", x_um, y_um, config.rig.reservoir_width_um)
        .map_err(|e| usage(e.to_string()))
}

/// Refuse currents beyond `coils.max_current_a`.
pub fn check_currents(
    config: &Config,
    currents: &microsteer::physics::Currents,
) -> anyhow::Result<()> {
    currents
        .check_limit(config.coils.max_current_a)
        .map_err(|e| usage(e.to_string()))
}
