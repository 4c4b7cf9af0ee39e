//! Saving an identified timing (issue 26, item 2) beside the camera calibration: the loop
//! applies what it found and says so (`timing_identified`); the file is written here, at the
//! edge, off the loop, and read at the next start (`config::timing_file`).

use tokio::sync::broadcast::error::RecvError;

use crate::config::timing_file::{save, timing_path, SavedTiming};
use crate::config::Config;
use crate::runtime::{Event, LoopHandle};

/// Save every timing the loop identifies from now on (on the current tokio runtime).
pub fn spawn(loop_handle: &LoopHandle, config: &Config) {
    let path = timing_path(config);
    let rate_hz = config.control_loop.rate_hz;
    let mut events = loop_handle.subscribe_events();
    tokio::spawn(async move {
        loop {
            let (delay_s, interval, exposure_s, exposure_identified) = match events.recv().await {
                Ok(Event::TimingIdentified {
                    delay_s,
                    delay_interval_s,
                    exposure_s,
                    exposure_identified,
                    ..
                }) => (delay_s, delay_interval_s, exposure_s, exposure_identified),
                Ok(_) => continue,
                Err(RecvError::Lagged(n)) => {
                    tracing::error!(
                        missed = n,
                        "events missed: an identified timing may not be saved"
                    );
                    continue;
                }
                Err(RecvError::Closed) => break,
            };
            let timing = SavedTiming::identified_now(
                delay_s,
                interval,
                exposure_s,
                exposure_identified,
                rate_hz,
            );
            let path = path.clone();
            let saved =
                tokio::task::spawn_blocking(move || save(&path, &timing).map(|()| path)).await;
            match saved {
                Ok(Ok(path)) => tracing::info!(path = %path.display(), "identified timing saved"),
                Ok(Err(e)) => tracing::error!(error = %e, "the identified timing was not saved"),
                Err(e) => tracing::error!(error = %e, "the identified timing was not saved"),
            }
        }
    });
}
