//! Roles and the control lease.
//!
//! Anonymous clients are viewers (a demonstration link needs no secret). Operators present the
//! operator token: `Authorization: Bearer <token>` on REST, the WebSocket subprotocol
//! `bearer.<token>` on `/ws`. One operator at a time holds the control lease; commands from an
//! operator take a free lease, and are refused while another holds it (take it over with
//! `POST /lease` and `"take_over": true`). A lease lapses when its holder is silent for
//! `lease_timeout_s`; if the loop was driving, that latches an operator-lost fault.

use std::sync::Mutex;
use std::time::{Duration, Instant};

use axum::http::HeaderMap;
use serde::Serialize;

use super::error::ApiError;

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, utoipa::ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum Role {
    Viewer,
    Operator,
}

/// Who is asking.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Actor {
    pub role: Role,
    /// A name for the lease and the audit log: `X-Microsteer-Client` on REST, the session on
    /// WebSocket.
    pub client: String,
}

/// Compare in constant time, so the token cannot be guessed byte by byte from timings.
pub fn token_matches(given: &str, expected: &str) -> bool {
    let (a, b) = (given.as_bytes(), expected.as_bytes());
    if a.len() != b.len() {
        return false;
    }
    a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

/// The actor of a REST request; a wrong token is an error, no token a viewer.
pub fn actor_from_headers(headers: &HeaderMap, token: &str) -> Result<Actor, ApiError> {
    let client = headers
        .get("x-microsteer-client")
        .and_then(|v| v.to_str().ok())
        .map(|s| {
            s.chars()
                .filter(|c| !c.is_control())
                .take(64)
                .collect::<String>()
        })
        .filter(|s| !s.is_empty())
        .unwrap_or_else(|| "rest".to_string());
    match headers.get(axum::http::header::AUTHORIZATION) {
        None => Ok(Actor {
            role: Role::Viewer,
            client,
        }),
        Some(value) => {
            let text = value.to_str().unwrap_or("").trim();
            // The scheme is case-insensitive (RFC 9110 section 11.1).
            let given = match text.split_once(' ') {
                Some((scheme, rest)) if scheme.eq_ignore_ascii_case("bearer") => rest.trim(),
                _ => "",
            };
            if token_matches(given, token) {
                Ok(Actor {
                    role: Role::Operator,
                    client,
                })
            } else {
                Err(ApiError::forbidden("the operator token is wrong"))
            }
        }
    }
}

/// The lease holder, as every client sees it.
#[derive(Clone, Debug, PartialEq, Serialize, utoipa::ToSchema)]
pub struct LeaseInfo {
    pub holder: Option<String>,
    /// Seconds since it was taken.
    pub held_for_s: f64,
    /// Seconds left before it lapses without a heartbeat.
    pub expires_in_s: f64,
    pub timeout_s: f64,
}

struct Held {
    client: String,
    since: Instant,
    last_seen: Instant,
}

pub struct Lease {
    held: Mutex<Option<Held>>,
    timeout: Duration,
}

impl Lease {
    pub fn new(timeout: Duration) -> Self {
        Lease {
            held: Mutex::new(None),
            timeout,
        }
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Option<Held>> {
        self.held.lock().unwrap_or_else(|e| e.into_inner())
    }

    pub fn info(&self) -> LeaseInfo {
        let held = self.lock();
        let timeout_s = self.timeout.as_secs_f64();
        match held.as_ref() {
            Some(h) => LeaseInfo {
                holder: Some(h.client.clone()),
                held_for_s: h.since.elapsed().as_secs_f64(),
                expires_in_s: (timeout_s - h.last_seen.elapsed().as_secs_f64()).max(0.0),
                timeout_s,
            },
            None => LeaseInfo {
                holder: None,
                held_for_s: 0.0,
                expires_in_s: 0.0,
                timeout_s,
            },
        }
    }

    /// Let `actor` command: take a free lease, refresh their own, refuse another's.
    pub fn authorize(&self, actor: &Actor) -> Result<(), ApiError> {
        if actor.role != Role::Operator {
            return Err(ApiError::unauthorized());
        }
        let mut held = self.lock();
        match held.as_mut() {
            Some(h) if h.client == actor.client => {
                h.last_seen = Instant::now();
                Ok(())
            }
            Some(h) => Err(ApiError::conflict(
                "lease_held",
                format!(
                    "{} holds the control lease: ask them to release it, or take it over with POST /api/v1/lease {{\"take_over\": true}}",
                    h.client
                ),
            )),
            None => {
                let now = Instant::now();
                *held = Some(Held {
                    client: actor.client.clone(),
                    since: now,
                    last_seen: now,
                });
                Ok(())
            }
        }
    }

    /// Take the lease, over another holder only with `take_over`. Returns the previous holder.
    pub fn acquire(&self, actor: &Actor, take_over: bool) -> Result<Option<String>, ApiError> {
        if actor.role != Role::Operator {
            return Err(ApiError::unauthorized());
        }
        let mut held = self.lock();
        let previous = held.as_ref().map(|h| h.client.clone());
        if let Some(p) = &previous {
            if p != &actor.client && !take_over {
                return Err(ApiError::conflict(
                    "lease_held",
                    format!(
                        "{p} holds the control lease; send \"take_over\": true to take it over"
                    ),
                ));
            }
        }
        let now = Instant::now();
        let since = match held.as_ref() {
            Some(h) if h.client == actor.client => h.since,
            _ => now,
        };
        *held = Some(Held {
            client: actor.client.clone(),
            since,
            last_seen: now,
        });
        Ok(previous.filter(|p| p != &actor.client))
    }

    /// Refresh the holder's heartbeat (no effect for others).
    pub fn heartbeat(&self, client: &str) {
        if let Some(h) = self.lock().as_mut().filter(|h| h.client == client) {
            h.last_seen = Instant::now();
        }
    }

    pub fn release(&self, actor: &Actor) -> Result<(), ApiError> {
        if actor.role != Role::Operator {
            return Err(ApiError::unauthorized());
        }
        let mut held = self.lock();
        match held.as_ref() {
            Some(h) if h.client != actor.client => Err(ApiError::conflict(
                "lease_held",
                format!("{} holds the control lease, not {}", h.client, actor.client),
            )),
            _ => {
                *held = None;
                Ok(())
            }
        }
    }

    /// Drop a lease whose holder has been silent too long; returns who it was.
    pub fn expire(&self) -> Option<String> {
        let mut held = self.lock();
        if held
            .as_ref()
            .is_some_and(|h| h.last_seen.elapsed() > self.timeout)
        {
            return held.take().map(|h| h.client);
        }
        None
    }

    /// The holder's name, if it is `client`'s.
    pub fn holds(&self, client: &str) -> bool {
        self.lock().as_ref().is_some_and(|h| h.client == client)
    }
}

/// A new random operator token (hex of 16 bytes).
pub fn new_token() -> String {
    use rand::RngCore;
    let mut bytes = [0u8; 16];
    rand::rng().fill_bytes(&mut bytes);
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn op(name: &str) -> Actor {
        Actor {
            role: Role::Operator,
            client: name.into(),
        }
    }

    #[test]
    fn one_holder_at_a_time_with_take_over() {
        let lease = Lease::new(Duration::from_secs(5));
        lease.authorize(&op("a")).unwrap();
        assert_eq!(lease.authorize(&op("b")).unwrap_err().error, "lease_held");
        assert!(lease.acquire(&op("b"), false).is_err());
        assert_eq!(lease.acquire(&op("b"), true).unwrap(), Some("a".into()));
        assert_eq!(lease.info().holder.as_deref(), Some("b"));
        let viewer = Actor {
            role: Role::Viewer,
            client: "v".into(),
        };
        assert_eq!(lease.authorize(&viewer).unwrap_err().error, "unauthorized");
    }

    #[test]
    fn silent_holders_lapse() {
        let lease = Lease::new(Duration::from_millis(1));
        lease.authorize(&op("a")).unwrap();
        std::thread::sleep(Duration::from_millis(5));
        assert_eq!(lease.expire().as_deref(), Some("a"));
        assert!(lease.info().holder.is_none());
    }

    #[test]
    fn tokens_compare_exactly() {
        assert!(token_matches("abc", "abc"));
        assert!(!token_matches("abd", "abc"));
        assert!(!token_matches("ab", "abc"));
        assert_eq!(new_token().len(), 32);
    }
}
