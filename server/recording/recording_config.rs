//! `[recording]`: where runs are kept, how much disk they may take, and the waits' tolerance.

use serde::{Deserialize, Serialize};

use crate::params::{count_in, positive, ParamResult};

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct RecordingConfig {
    /// The data directory (the catalog `runs.sqlite` and `runs/<id>.mcap`); empty (the default)
    /// means `$XDG_DATA_HOME/microsteer`, else `~/.local/share/microsteer`. `serve --data-dir`
    /// overrides it. Relative paths resolve against the config file.
    pub data_dir: String,
    /// Largest recording of one run [MB]; a run that reaches it stops with a `run_stopped`
    /// event (reason `disk_limit`). Default 2048.
    pub max_run_mb: f64,
    /// Largest total of all recordings [MB]; a start beyond it is refused, a run that reaches it
    /// stops (reason `total_disk_limit`). Default 20480.
    pub max_total_mb: f64,
    /// Ticks the recorder's queue holds before the loop drops (and counts) them. Default 256.
    pub queue_ticks: usize,
    /// The current chunk is written out and flushed this often [s]: a `kill -9` loses at most
    /// about this much. Default 0.5.
    pub flush_interval_s: f64,
    /// `arrived` is sent when the estimate comes this close to the target [um]. Default 5.
    pub arrive_um: f64,
    /// Replay reads served at once (frames, samples.csv, timelines, downloads of a run still
    /// recording); each holds about one chunk of a recording in memory. More are answered 503
    /// `busy` with `Retry-After`. Default 2.
    pub replay_reads: usize,
}

impl Default for RecordingConfig {
    fn default() -> Self {
        RecordingConfig {
            data_dir: String::new(),
            max_run_mb: 2048.0,
            max_total_mb: 20480.0,
            queue_ticks: 256,
            flush_interval_s: 0.5,
            arrive_um: 5.0,
            replay_reads: 2,
        }
    }
}

impl RecordingConfig {
    pub fn validate(&self) -> ParamResult {
        positive("max_run_mb", self.max_run_mb)?;
        positive("max_total_mb", self.max_total_mb)?;
        count_in("queue_ticks", self.queue_ticks, 2, 1 << 20)?;
        positive("flush_interval_s", self.flush_interval_s)?;
        positive("arrive_um", self.arrive_um)?;
        count_in("replay_reads", self.replay_reads, 1, 64)
    }

    /// The data directory when none is configured: the user's data directory (XDG).
    pub fn default_data_dir() -> std::path::PathBuf {
        crate::config::defaults::xdg_data_home()
    }
}
