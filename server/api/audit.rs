//! The audit log: who did what, when, with what outcome, denials included (as EPICS caPutLog).
//! Written to the log (target `audit`) and kept in memory for `GET /api/v1/audit`.

use std::collections::VecDeque;
use std::sync::Mutex;

use serde::Serialize;

use super::auth::Actor;
use super::error::ApiError;

#[derive(Clone, Debug, Serialize, utoipa::ToSchema)]
pub struct AuditEntry {
    /// Seconds since the Unix epoch.
    pub unix_time_s: f64,
    pub client: String,
    pub role: super::auth::Role,
    pub action: &'static str,
    pub ok: bool,
    /// The error code when refused.
    pub error: Option<&'static str>,
    pub message: Option<String>,
}

pub struct AuditLog {
    entries: Mutex<VecDeque<AuditEntry>>,
    capacity: usize,
}

impl AuditLog {
    pub fn new(capacity: usize) -> Self {
        AuditLog {
            entries: Mutex::new(VecDeque::with_capacity(capacity)),
            capacity,
        }
    }

    pub fn record<T>(&self, actor: &Actor, action: &'static str, result: &Result<T, ApiError>) {
        let unix_time_s = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0.0, |d| d.as_secs_f64());
        let entry = AuditEntry {
            unix_time_s,
            client: actor.client.clone(),
            role: actor.role,
            action,
            ok: result.is_ok(),
            error: result.as_ref().err().map(|e| e.error),
            message: result.as_ref().err().map(|e| e.message.clone()),
        };
        tracing::info!(target: "audit", client = %entry.client, role = ?entry.role, action, ok = entry.ok, error = ?entry.error);
        let mut entries = self.entries.lock().unwrap_or_else(|e| e.into_inner());
        if entries.len() == self.capacity {
            entries.pop_front();
        }
        entries.push_back(entry);
    }

    pub fn recent(&self) -> Vec<AuditEntry> {
        self.entries
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .iter()
            .cloned()
            .collect()
    }
}
