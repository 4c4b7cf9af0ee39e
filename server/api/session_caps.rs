//! Caps on what clients hold open (issue 11 item 5), per client network ([`ClientKey`]: all of
//! loopback is one, IPv6 by /64) and in all: TCP connections
//! (`server.max_connections[_per_address]`, counted by [`super::listener::CappedListener`]) and
//! WebSocket sessions (`server.max_ws_sessions[_per_address]`). Each holds a [`SessionSlot`]
//! for as long as it lives, so one machine opening sockets in a loop cannot take every place
//! the server has from the lab's other viewers. Beside them, small reserves that only the
//! operator token opens (`server.operator_connections`, `server.operator_sessions`): no number
//! of anonymous sockets keeps an operator out (issue 24 item 3).

use std::collections::HashMap;
use std::sync::{Arc, Mutex};

use axum::http::StatusCode;

use super::client_key::ClientKey;
use super::error::ApiError;

pub use super::listener::CappedListener;

pub struct SessionCaps {
    total: usize,
    per_address: usize,
    /// What is counted ("WebSocket sessions"), the refusals' error code, and the two settings.
    what: &'static str,
    code: &'static str,
    keys: (&'static str, &'static str),
    /// Open sessions per address (`None`: a connection without a peer address, in-process).
    open: Mutex<HashMap<ClientKey, usize>>,
}

/// One open session; dropping it frees its place.
pub struct SessionSlot {
    caps: Arc<SessionCaps>,
    address: ClientKey,
}

impl SessionCaps {
    /// WebSocket sessions: `server.max_ws_sessions` in all, `..._per_address` each.
    pub fn sessions(total: usize, per_address: usize) -> Arc<SessionCaps> {
        Self::new(
            total,
            per_address,
            "WebSocket sessions",
            "too_many_sessions",
            (
                "server.max_ws_sessions",
                "server.max_ws_sessions_per_address",
            ),
        )
    }

    /// TCP connections: `server.max_connections` in all, `..._per_address` each.
    pub fn connections(total: usize, per_address: usize) -> Arc<SessionCaps> {
        Self::new(
            total,
            per_address,
            "connections",
            "too_many_connections",
            (
                "server.max_connections",
                "server.max_connections_per_address",
            ),
        )
    }

    /// The operator's reserve of TCP connections (`server.operator_connections`), for those
    /// over the caps that present the operator token.
    pub fn operator_connections(total: usize) -> Arc<SessionCaps> {
        Self::new(
            total,
            total,
            "operator connections over the caps",
            "too_many_connections",
            ("server.operator_connections", "server.operator_connections"),
        )
    }

    /// The operator's reserve of WebSocket sessions (`server.operator_sessions`).
    pub fn operator_sessions(total: usize) -> Arc<SessionCaps> {
        Self::new(
            total,
            total,
            "operator sessions over the caps",
            "too_many_sessions",
            ("server.operator_sessions", "server.operator_sessions"),
        )
    }

    fn new(
        total: usize,
        per_address: usize,
        what: &'static str,
        code: &'static str,
        keys: (&'static str, &'static str),
    ) -> Arc<SessionCaps> {
        Arc::new(SessionCaps {
            total,
            per_address,
            what,
            code,
            keys,
            open: Mutex::new(HashMap::new()),
        })
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, HashMap<ClientKey, usize>> {
        self.open.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// A place for a new session from `address`, or why not: 429 when that address has its
    /// share open, 503 when the server has every session it takes.
    pub fn admit(self: &Arc<Self>, address: ClientKey) -> Result<SessionSlot, ApiError> {
        let mut open = self.lock();
        let in_all: usize = open.values().sum();
        if in_all >= self.total {
            return Err(ApiError::new(
                StatusCode::SERVICE_UNAVAILABLE,
                self.code,
                format!(
                    "the server has {in_all} {} open, its limit ({}): try again later",
                    self.what, self.keys.0
                ),
            ));
        }
        let mine = open.entry(address).or_insert(0);
        if *mine >= self.per_address {
            let from = address.to_string();
            return Err(ApiError::new(
                StatusCode::TOO_MANY_REQUESTS,
                self.code,
                format!(
                    "{from} has {mine} {} open, the limit per address ({}): close one first",
                    self.what, self.keys.1
                ),
            ));
        }
        *mine += 1;
        Ok(SessionSlot {
            caps: self.clone(),
            address,
        })
    }

    /// Open now, in all.
    pub fn open(&self) -> usize {
        self.lock().values().sum()
    }
}

impl Drop for SessionSlot {
    fn drop(&mut self) {
        let mut open = self.caps.lock();
        if let Some(n) = open.get_mut(&self.address) {
            *n = n.saturating_sub(1);
            if *n == 0 {
                open.remove(&self.address);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_address_has_its_share_and_the_total_holds() {
        let caps = SessionCaps::sessions(3, 2);
        let a = ClientKey::of(Some("10.0.0.1".parse().unwrap()));
        let b = ClientKey::of(Some("10.0.0.2".parse().unwrap()));
        let a1 = caps.admit(a).unwrap();
        let _a2 = caps.admit(a).unwrap();
        assert_eq!(
            caps.admit(a).err().unwrap().status,
            StatusCode::TOO_MANY_REQUESTS
        );
        let _b1 = caps.admit(b).unwrap();
        let full = caps.admit(b).err().unwrap();
        assert_eq!(full.status, StatusCode::SERVICE_UNAVAILABLE);
        assert!(
            full.message.contains("server.max_ws_sessions"),
            "{}",
            full.message
        );
        drop(a1);
        assert_eq!(caps.open(), 2);
        caps.admit(a).unwrap();
    }
}
