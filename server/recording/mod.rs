//! Recorded runs: every tick, event, command and (every Nth) camera frame of a run written to
//! one MCAP file on the recorder's own thread, listed in a SQLite catalog, exported as CSV; and
//! the event log scripts wait on (`GET /api/v1/events`).
//!
//! The loop hands each tick to the recorder through [`crate::runtime::TickSink`] without
//! waiting (a full queue drops the tick and counts it); nothing here can stop the loop or the
//! coils. I/O: the data directory (`runs.sqlite`, `runs/<id>.mcap`).

pub mod catalog;
pub mod event_log;
pub mod mcap_file;
pub mod metrics;
pub mod recorder;
pub mod recording_config;
pub mod replay;
pub mod run_index;
pub mod scrub;
pub mod tick_record;

pub use catalog::{RunFilter, RunInfo};
pub use event_log::EventLog;
pub use recorder::{Recorder, RecordingError, StartRun};
pub use recording_config::RecordingConfig;
