//! Telemetry for the sockets, serialised once per tick for every session, in two forms:
//! whole, and without the parts that change only by command (waypoints, obstacles, the
//! controller, the calibration), which carry revisions (`runtime::telemetry::Revisions`).
//!
//! A session that subscribed with `{"telemetry": {"changes_only": true}}` gets the whole form
//! whenever one of those revisions differs from what it was last sent whole, and the short
//! form otherwise. The short form names what it leaves out in `unchanged`: the client keeps
//! those from the last whole message. Obstacles that move change every tick, so while one
//! moves they are always sent.

use std::sync::Arc;

use serde::{Deserialize, Serialize};
use serde_json::{json, Value};
use tokio::sync::watch;
use utoipa::ToSchema;

use super::auth::Lease;
use crate::runtime::{LoopHandle, Telemetry};

/// The telemetry keys that change only with a revision, and the revision each goes with.
pub const SLOW_KEYS: [&str; 5] = [
    "waypoints_um",
    "waypoints_closed",
    "obstacles",
    "control",
    "calibration",
];

/// The revisions of the slow parts as one message carries them; `obstacles` is `None` while
/// an obstacle moves (its part then goes in every message).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SlowRevisions {
    waypoints: u64,
    obstacles: Option<u64>,
    controller: u64,
    calibration: u64,
}

/// One tick's telemetry, serialised both ways.
#[derive(Debug)]
pub struct TelemetryJson {
    /// Every field.
    pub whole: Arc<str>,
    /// Without the slow parts, which `unchanged` lists.
    pub changes: Arc<str>,
    pub slow: SlowRevisions,
}

impl TelemetryJson {
    /// Serialise `t` (with the lease) as a `telemetry` message, both ways.
    pub fn of(t: &Telemetry, lease: &Lease) -> TelemetryJson {
        let moving = t.obstacles.iter().any(|o| o.moving);
        let slow = SlowRevisions {
            waypoints: t.revisions.waypoints,
            obstacles: (!moving).then_some(t.revisions.obstacles),
            controller: t.revisions.controller,
            calibration: t.revisions.calibration,
        };
        let Ok(Value::Object(mut m)) = serde_json::to_value(t) else {
            return TelemetryJson {
                whole: Arc::from("{}"),
                changes: Arc::from("{}"),
                slow,
            };
        };
        m.insert("type".into(), json!("telemetry"));
        m.insert("lease".into(), json!(lease.info()));
        let text = |m: &serde_json::Map<String, Value>| -> Arc<str> {
            Arc::from(serde_json::to_string(m).unwrap_or_else(|_| "{}".into()))
        };
        let whole = text(&m);
        let left_out: Vec<&str> = SLOW_KEYS
            .into_iter()
            .filter(|k| !(moving && *k == "obstacles"))
            .collect();
        for k in &left_out {
            m.remove(*k);
        }
        m.insert("unchanged".into(), json!(left_out));
        TelemetryJson {
            whole,
            changes: text(&m),
            slow,
        }
    }
}

/// Serialise the loop's telemetry on every change, for every session (a task on the current
/// runtime).
pub fn spawn(loop_handle: &LoopHandle, lease: Arc<Lease>) -> watch::Receiver<Arc<TelemetryJson>> {
    let mut telemetry = loop_handle.subscribe_telemetry();
    let first = TelemetryJson::of(&telemetry.borrow_and_update(), &lease);
    let (tx, rx) = watch::channel(Arc::new(first));
    tokio::spawn(async move {
        while telemetry.changed().await.is_ok() {
            let t = telemetry.borrow_and_update().clone();
            if tx.send(Arc::new(TelemetryJson::of(&t, &lease))).is_err() {
                break;
            }
        }
    });
    rx
}

/// What a client asks of its telemetry; a field left out keeps its present value.
#[derive(Clone, Debug, Default, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct TelemetryRequest {
    /// Leave out the parts that did not change since this session last got them (listed in
    /// `unchanged`).
    pub changes_only: Option<bool>,
    /// Messages per second at most, above 0 and up to `server.telemetry_hz` [Hz].
    pub max_hz: Option<f64>,
}

/// The telemetry a session gets now.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, ToSchema)]
pub struct TelemetrySetting {
    pub changes_only: bool,
    /// Messages per second at most [Hz].
    pub max_hz: f64,
}

impl TelemetrySetting {
    /// This setting with `request` applied; a refusal names the field and why.
    pub fn updated(
        &self,
        request: &TelemetryRequest,
        server_max_hz: f64,
    ) -> Result<TelemetrySetting, (String, String)> {
        let mut next = *self;
        if let Some(c) = request.changes_only {
            next.changes_only = c;
        }
        if let Some(hz) = request.max_hz {
            let least = super::frame_streams::MIN_RATE_HZ;
            if !(hz.is_finite() && hz >= least && hz <= server_max_hz) {
                return Err((
                    "telemetry.max_hz".into(),
                    format!(
                        "must be from {least} to {server_max_hz} Hz (server.telemetry_hz), got {hz}"
                    ),
                ));
            }
            next.max_hz = hz;
        }
        Ok(next)
    }

    /// The least time between two messages.
    pub fn gap(&self) -> std::time::Duration {
        std::time::Duration::from_secs_f64(1.0 / self.max_hz)
    }
}

/// One session's telemetry: its setting and what it was last sent whole.
#[derive(Debug)]
pub struct TelemetrySubscription {
    pub setting: TelemetrySetting,
    sent_whole: Option<SlowRevisions>,
}

impl TelemetrySubscription {
    pub fn new(setting: TelemetrySetting) -> Self {
        TelemetrySubscription {
            setting,
            sent_whole: None,
        }
    }

    /// The message to send this session for `t`.
    pub fn pick(&mut self, t: &TelemetryJson) -> Arc<str> {
        if self.setting.changes_only && self.sent_whole == Some(t.slow) {
            return t.changes.clone();
        }
        self.sent_whole = Some(t.slow);
        t.whole.clone()
    }
}
