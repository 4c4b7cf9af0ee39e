//! `GET /costmap`, shared by every client and kept off the loop thread (issues 11 and 16): the
//! weight map is built on the blocking pool from the telemetry's obstacles and calibration, once
//! per change of either (once per tick while an obstacle moves), and every client asking for the
//! same state gets the same JSON bytes. A flood of anonymous viewers costs one map per change,
//! and the loop never sees it.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

use bytes::Bytes;
use tokio::sync::Mutex;

use super::error::ApiError;
use crate::config::Config;
use crate::runtime::{cost_map_of, Telemetry};

/// What the map depends on.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct Key {
    obstacles: u64,
    calibration: u64,
    /// The tick, when an obstacle moves (the map then changes every tick).
    moving_at: Option<u64>,
}

impl Key {
    fn of(t: &Telemetry) -> Key {
        Key {
            obstacles: t.revisions.obstacles,
            calibration: t.revisions.calibration,
            moving_at: t.obstacles.iter().any(|o| o.moving).then_some(t.tick),
        }
    }
}

/// The last map built, and how many were built.
#[derive(Default)]
pub struct CostMapCache {
    /// Held while a map is built, so that clients asking at once wait for that one map.
    last: Mutex<Option<(Key, Bytes)>>,
    built: AtomicU64,
}

impl CostMapCache {
    /// The map for telemetry `t` as JSON, built only when `t` differs from the last one built.
    pub async fn get(&self, config: &Arc<Config>, t: Arc<Telemetry>) -> Result<Bytes, ApiError> {
        let key = Key::of(&t);
        let mut last = self.last.lock().await;
        if let Some((k, body)) = last.as_ref() {
            if *k == key {
                return Ok(body.clone());
            }
        }
        let config = config.clone();
        let map = tokio::task::spawn_blocking(move || cost_map_of(&config, &t))
            .await
            .map_err(|e| ApiError::internal(format!("the cost map: {e}")))??;
        let body =
            Bytes::from(serde_json::to_vec(&map).map_err(|e| ApiError::internal(e.to_string()))?);
        self.built.fetch_add(1, Ordering::Relaxed);
        *last = Some((key, body.clone()));
        Ok(body)
    }

    /// Maps built since start (each for a new state of the obstacles or the calibration).
    pub fn built(&self) -> u64 {
        self.built.load(Ordering::Relaxed)
    }
}
