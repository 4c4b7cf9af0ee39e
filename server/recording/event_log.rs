//! What a script waits for: `arrived`, `path_done`, `fault`, `run_started`, `run_stopped`,
//! `model_mismatch` / `model_matched` (the estimator's model stopped or started fitting again)
//! (and mode changes), numbered, kept for `GET /api/v1/events?after=N&wait_s=S`.
//!
//! `arrived` and `path_done` are derived here from the telemetry and published to every
//! client as loop events (so the WebSocket carries them too): `arrived` when the estimate comes
//! within `recording.arrive_um` of the target while a target mode drives (hold, potential,
//! combined); `path_done` when, following an open path, the controller says it finished. Each
//! fires once until the target, the waypoints or the mode change.

use std::collections::VecDeque;
use std::sync::Arc;
use std::sync::Mutex;
use std::time::Duration;

use serde_json::{json, Value};
use tokio::sync::watch;

use crate::runtime::{Event, LoopHandle, Mode, Telemetry};

/// Entries kept.
const CAPACITY: usize = 1000;

pub struct EventLog {
    entries: Mutex<VecDeque<Value>>,
    /// The newest entry's number (0: none yet).
    last: watch::Sender<u64>,
}

/// The kinds kept (the `event` field of [`Event`]).
pub const KINDS: &[&str] = &[
    "arrived",
    "path_done",
    "fault",
    "faults_cleared",
    "mode_changed",
    "run_started",
    "run_stopped",
    "model_mismatch",
    "model_matched",
    "timing_identified",
    "timing_failed",
];

impl EventLog {
    /// The log of `loop_handle`'s events, and the task that derives `arrived` and `path_done`
    /// (on the current tokio runtime).
    pub fn spawn(loop_handle: &LoopHandle, arrive_um: f64) -> Arc<EventLog> {
        let log = Arc::new(EventLog {
            entries: Mutex::new(VecDeque::with_capacity(CAPACITY)),
            last: watch::channel(0).0,
        });
        let mut events = loop_handle.subscribe_events();
        let keep = log.clone();
        tokio::spawn(async move {
            use tokio::sync::broadcast::error::RecvError;
            loop {
                match events.recv().await {
                    Ok(e) => keep.push(&e),
                    Err(RecvError::Lagged(_)) => continue,
                    Err(RecvError::Closed) => break,
                }
            }
        });
        let mut telemetry = loop_handle.subscribe_telemetry();
        let handle = loop_handle.clone();
        tokio::spawn(async move {
            let mut goals = Goals::default();
            while telemetry.changed().await.is_ok() {
                let t = telemetry.borrow_and_update().clone();
                for e in goals.update(&t, arrive_um) {
                    handle.publish_event(e);
                }
            }
        });
        log
    }

    fn push(&self, e: &Event) {
        let mut v = serde_json::to_value(e).unwrap_or(Value::Null);
        let kind = v["event"].as_str().unwrap_or("").to_string();
        if !KINDS.contains(&kind.as_str()) {
            return;
        }
        let mut entries = self.entries.lock().unwrap_or_else(|e| e.into_inner());
        let seq = *self.last.borrow() + 1;
        v["seq"] = json!(seq);
        v["unix_time_s"] = json!(std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0.0, |d| d.as_secs_f64()));
        if entries.len() == CAPACITY {
            entries.pop_front();
        }
        entries.push_back(v);
        drop(entries);
        self.last.send_replace(seq);
    }

    /// The newest entry's number.
    pub fn last_seq(&self) -> u64 {
        *self.last.borrow()
    }

    fn after(&self, after: u64, kinds: &Option<Vec<String>>) -> Vec<Value> {
        self.entries
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .iter()
            .filter(|v| v["seq"].as_u64().unwrap_or(0) > after)
            .filter(|v| {
                kinds
                    .as_ref()
                    .is_none_or(|k| k.iter().any(|k| v["event"] == k.as_str()))
            })
            .cloned()
            .collect()
    }

    /// The entries after `after` (of `kinds`, when given), waiting up to `wait` for one.
    pub async fn wait(&self, after: u64, wait: Duration, kinds: Option<Vec<String>>) -> Vec<Value> {
        let mut last = self.last.subscribe();
        let deadline = tokio::time::Instant::now() + wait;
        loop {
            let found = self.after(after, &kinds);
            if !found.is_empty() {
                return found;
            }
            match tokio::time::timeout_at(deadline, last.changed()).await {
                Ok(Ok(())) => continue,
                _ => return Vec::new(),
            }
        }
    }
}

/// Edge detection of `arrived` and `path_done`.
#[derive(Default)]
struct Goals {
    arrived: bool,
    path_done: bool,
    /// (target revision, waypoints revision, mode) when the flags were set.
    key: Option<(u64, u64, Mode)>,
}

impl Goals {
    fn update(&mut self, t: &Telemetry, arrive_um: f64) -> Vec<Event> {
        let key = (t.revisions.target, t.revisions.waypoints, t.mode);
        if self.key != Some(key) {
            *self = Goals {
                key: Some(key),
                ..Goals::default()
            };
        }
        let mut out = Vec::new();
        let to_target = matches!(t.mode, Mode::Hold | Mode::Potential | Mode::Combined);
        if let (true, Some(target), Some(e)) = (to_target, t.target_um, t.estimate) {
            let d = ((e.x_um - target[0]).powi(2) + (e.y_um - target[1]).powi(2)).sqrt();
            if d <= arrive_um && !self.arrived {
                self.arrived = true;
                out.push(Event::Arrived {
                    time_s: t.time_s,
                    target_um: target,
                    distance_um: d,
                });
            }
        }
        if t.mode == Mode::Follow && !t.waypoints_closed && t.finished && !self.path_done {
            self.path_done = true;
            out.push(Event::PathDone { time_s: t.time_s });
        }
        out
    }
}
