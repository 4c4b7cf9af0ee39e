//! Caps on open WebSocket sessions (issue 11 item 5), per client address and in all
//! (`server.max_ws_sessions_per_address`, `server.max_ws_sessions`): each session holds a
//! [`SessionSlot`] for as long as it lives, so one machine opening sockets in a loop cannot
//! take every session the server can carry from the lab's other viewers.

use std::collections::HashMap;
use std::net::IpAddr;
use std::sync::{Arc, Mutex};

use axum::http::StatusCode;

use super::error::ApiError;

pub struct SessionCaps {
    total: usize,
    per_address: usize,
    /// Open sessions per address (`None`: a connection without a peer address, in-process).
    open: Mutex<HashMap<Option<IpAddr>, usize>>,
}

/// One open session; dropping it frees its place.
pub struct SessionSlot {
    caps: Arc<SessionCaps>,
    address: Option<IpAddr>,
}

impl SessionCaps {
    pub fn new(total: usize, per_address: usize) -> Arc<SessionCaps> {
        Arc::new(SessionCaps {
            total,
            per_address,
            open: Mutex::new(HashMap::new()),
        })
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, HashMap<Option<IpAddr>, usize>> {
        self.open.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// A place for a new session from `address`, or why not: 429 when that address has its
    /// share open, 503 when the server has every session it takes.
    pub fn admit(self: &Arc<Self>, address: Option<IpAddr>) -> Result<SessionSlot, ApiError> {
        let mut open = self.lock();
        let in_all: usize = open.values().sum();
        if in_all >= self.total {
            return Err(ApiError::new(
                StatusCode::SERVICE_UNAVAILABLE,
                "too_many_sessions",
                format!(
                    "the server has {in_all} WebSocket sessions open, its limit (server.max_ws_sessions): try again later"
                ),
            ));
        }
        let mine = open.entry(address).or_insert(0);
        if *mine >= self.per_address {
            let from = address.map_or("this client".to_string(), |a| a.to_string());
            return Err(ApiError::new(
                StatusCode::TOO_MANY_REQUESTS,
                "too_many_sessions",
                format!(
                    "{from} has {mine} WebSocket sessions open, the limit per address (server.max_ws_sessions_per_address): close one first"
                ),
            ));
        }
        *mine += 1;
        Ok(SessionSlot {
            caps: self.clone(),
            address,
        })
    }

    /// Sessions open now, in all.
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
        let caps = SessionCaps::new(3, 2);
        let a: Option<IpAddr> = Some("10.0.0.1".parse().unwrap());
        let b: Option<IpAddr> = Some("10.0.0.2".parse().unwrap());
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
