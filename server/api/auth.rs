//! Roles and the control lease.
//!
//! Anonymous clients are viewers (a demonstration link needs no secret). Operators present the
//! operator token: `Authorization: Bearer <token>` on REST (the scheme in any case), the
//! WebSocket subprotocol `bearer.<token>` on `/ws`. One operator at a time holds the control
//! lease, and the lease is known by its **lease id**, an unguessable 128-bit value handed out
//! only to whoever acquires it (`POST /lease`, or a WebSocket session's first command while the
//! lease is free). On REST, commands and heartbeats carry it in `X-Microsteer-Lease` beside the
//! token; a WebSocket session keeps the id it acquired (the socket itself was authenticated
//! once). A name (`X-Microsteer-Client`, or the session) is only a label for people and the
//! audit log: nothing anonymous and nothing that only knows the holder's name refreshes a lease.
//! Another operator takes the lease over with `POST /lease` and `"take_over": true`. A lease
//! lapses when its holder is silent for `lease_timeout_s`; if the loop was driving, that latches
//! an operator-lost fault; releasing it while driving puts the rig in a safe state.

use std::sync::Mutex;
use std::time::{Duration, Instant};

use axum::http::HeaderMap;
use serde::Serialize;

use super::client_key::ClientKey;
use super::error::ApiError;
use crate::secret::Secret;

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
    /// A name for people and the audit log: `X-Microsteer-Client` on REST, the session on
    /// WebSocket. Not an identity.
    pub client: String,
    /// The lease id this client presents (`X-Microsteer-Lease`), or its session acquired.
    pub lease_id: Option<String>,
    /// A command may take a free lease for this client (a WebSocket session, which keeps the
    /// id); a REST client acquires it with `POST /lease` first.
    pub takes_free_lease: bool,
    /// The network the request came from (what anonymous budgets are counted by).
    pub peer: ClientKey,
}

impl Actor {
    /// The budget a command of this actor is charged to, once it is authorised: the lease it
    /// holds (known only to its holder), else the operator's network, else the viewer's.
    /// Never the client's label, which anyone can copy from `GET /lease`.
    pub fn budget(&self) -> Budget {
        match (&self.lease_id, self.role) {
            (Some(id), Role::Operator) => Budget::Lease(id.clone()),
            (_, Role::Operator) => Budget::Operator(self.peer),
            (_, Role::Viewer) => Budget::Anonymous(self.peer),
        }
    }
}

/// Whose command budget a request spends ([`super::rate_limit::RateLimiter`]).
#[derive(Clone, Debug, PartialEq, Eq, Hash)]
pub enum Budget {
    /// The lease holder, by its lease id.
    Lease(String),
    /// An operator without the lease (taking it), by network.
    Operator(ClientKey),
    /// An anonymous client, by network.
    Anonymous(ClientKey),
}

impl std::fmt::Display for Budget {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Budget::Lease(_) => f.write_str("the lease holder"),
            Budget::Operator(k) => write!(f, "operators from {k}"),
            Budget::Anonymous(k) => write!(f, "anonymous clients from {k}"),
        }
    }
}

/// Compare in constant time, so the token cannot be guessed byte by byte from timings.
pub fn token_matches(given: &str, expected: &str) -> bool {
    let (a, b) = (given.as_bytes(), expected.as_bytes());
    if a.len() != b.len() {
        return false;
    }
    a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

/// The actor of a REST request from inside the process (no peer address); a wrong token is an
/// error, no token a viewer.
pub fn actor_from_headers(headers: &HeaderMap, token: &Secret) -> Result<Actor, ApiError> {
    actor_of(headers, ClientKey::InProcess, token)
}

/// The operator token a request presents, if any: `Authorization: Bearer <token>` (the scheme
/// in any case, RFC 9110 section 11.1) or the WebSocket subprotocol `bearer.<token>`. `Some("")`
/// for an Authorization header that is not a bearer token.
pub fn presented_token(headers: &HeaderMap) -> Option<String> {
    if let Some(value) = headers.get(axum::http::header::AUTHORIZATION) {
        let text = value.to_str().unwrap_or("").trim();
        return Some(match text.split_once(' ') {
            Some((scheme, rest)) if scheme.eq_ignore_ascii_case("bearer") => rest.trim().into(),
            _ => String::new(),
        });
    }
    headers
        .get_all(axum::http::header::SEC_WEBSOCKET_PROTOCOL)
        .iter()
        .filter_map(|v| v.to_str().ok())
        .flat_map(|v| v.split(','))
        .find_map(|p| p.trim().strip_prefix("bearer.").map(str::to_string))
}

/// The actor of a REST request from `peer`; a wrong token is an error, no token a viewer.
pub fn actor_of(headers: &HeaderMap, peer: ClientKey, token: &Secret) -> Result<Actor, ApiError> {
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
    let lease_id = headers
        .get("x-microsteer-lease")
        .and_then(|v| v.to_str().ok())
        .map(|s| s.trim().to_string())
        .filter(|s| !s.is_empty());
    if headers.get(axum::http::header::AUTHORIZATION).is_none() {
        return Ok(Actor {
            role: Role::Viewer,
            client,
            lease_id: None,
            takes_free_lease: false,
            peer,
        });
    }
    let given = presented_token(headers).unwrap_or_default();
    if token_matches(&given, token.expose()) {
        Ok(Actor {
            role: Role::Operator,
            client,
            lease_id,
            takes_free_lease: false,
            peer,
        })
    } else {
        Err(ApiError::forbidden("the operator token is wrong"))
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
    id: String,
    client: String,
    since: Instant,
    last_seen: Instant,
}

pub struct Lease {
    held: Mutex<Option<Held>>,
    timeout: Duration,
}

/// A new lease id: 128 random bits as hex.
fn new_lease_id() -> String {
    new_token()
}

/// A command without the lease id: the credential is missing, so 401 (as a missing token is).
pub fn lease_required() -> ApiError {
    ApiError::new(
        axum::http::StatusCode::UNAUTHORIZED,
        "lease_required",
        "take the control lease first (POST /api/v1/lease), then send its lease_id in X-Microsteer-Lease with every command",
    )
}

/// A lease id that is not the lease held now, while nobody holds it (it lapsed or was
/// released): the request conflicts with the lease's state, so 409, with the same code.
fn lease_lapsed() -> ApiError {
    ApiError::conflict(
        "lease_required",
        "this lease id is not the lease held now (it lapsed or was released): take the control lease again (POST /api/v1/lease)",
    )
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

    /// Let `actor` command: the holder (by lease id) is refreshed; a free lease is taken only
    /// by a client that keeps the id (`takes_free_lease`, which then holds it in `lease_id`);
    /// anyone else is refused.
    pub fn authorize(&self, actor: &mut Actor) -> Result<(), ApiError> {
        if actor.role != Role::Operator {
            return Err(ApiError::unauthorized());
        }
        if actor.lease_id.is_none() && !actor.takes_free_lease {
            return Err(lease_required());
        }
        let mut held = self.lock();
        match held.as_mut() {
            Some(h) if actor.lease_id.as_deref().is_some_and(|id| token_matches(id, &h.id)) => {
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
            None if actor.takes_free_lease => {
                let now = Instant::now();
                let id = new_lease_id();
                *held = Some(Held {
                    id: id.clone(),
                    client: actor.client.clone(),
                    since: now,
                    last_seen: now,
                });
                actor.lease_id = Some(id);
                Ok(())
            }
            None => Err(lease_lapsed()),
        }
    }

    /// Take the lease, over another holder only with `take_over`. Returns the previous holder
    /// (when it was someone else) and the lease id, which `actor` keeps.
    pub fn acquire(
        &self,
        actor: &mut Actor,
        take_over: bool,
    ) -> Result<(Option<String>, String), ApiError> {
        if actor.role != Role::Operator {
            return Err(ApiError::unauthorized());
        }
        let mut held = self.lock();
        let now = Instant::now();
        if let Some(h) = held.as_mut() {
            if actor
                .lease_id
                .as_deref()
                .is_some_and(|id| token_matches(id, &h.id))
            {
                h.last_seen = now;
                return Ok((None, h.id.clone()));
            }
            if !take_over {
                return Err(ApiError::conflict(
                    "lease_held",
                    format!(
                        "{} holds the control lease; send \"take_over\": true to take it over",
                        h.client
                    ),
                ));
            }
        }
        let previous = held.take().map(|h| h.client);
        let id = new_lease_id();
        *held = Some(Held {
            id: id.clone(),
            client: actor.client.clone(),
            since: now,
            last_seen: now,
        });
        actor.lease_id = Some(id.clone());
        Ok((previous, id))
    }

    /// Refresh the lease whose id is `id`; false when it is not the lease held now.
    pub fn heartbeat(&self, id: &str) -> bool {
        match self.lock().as_mut().filter(|h| token_matches(id, &h.id)) {
            Some(h) => {
                h.last_seen = Instant::now();
                true
            }
            None => false,
        }
    }

    /// Give the lease back; true when `actor` held it (false: it was free already). Without a
    /// lease id there is nothing to give back: 401 `lease_required`.
    pub fn release(&self, actor: &Actor) -> Result<bool, ApiError> {
        if actor.role != Role::Operator {
            return Err(ApiError::unauthorized());
        }
        if actor.lease_id.is_none() {
            return Err(lease_required());
        }
        let mut held = self.lock();
        match held.as_ref() {
            None => Ok(false),
            Some(h)
                if actor
                    .lease_id
                    .as_deref()
                    .is_some_and(|id| token_matches(id, &h.id)) =>
            {
                *held = None;
                Ok(true)
            }
            Some(h) => Err(ApiError::conflict(
                "lease_held",
                format!(
                    "{} holds the control lease, and this request does not carry its lease id",
                    h.client
                ),
            )),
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
            lease_id: None,
            takes_free_lease: false,
            peer: ClientKey::InProcess,
        }
    }

    #[test]
    fn one_holder_at_a_time_known_by_its_id_with_take_over() {
        let lease = Lease::new(Duration::from_secs(5));
        let mut a = op("a");
        let missing = lease.authorize(&mut a).unwrap_err();
        assert_eq!(
            (missing.status.as_u16(), missing.error),
            (401, "lease_required")
        );
        let (_, id) = lease.acquire(&mut a, false).unwrap();
        assert_eq!(id.len(), 32);
        lease.authorize(&mut a).unwrap();
        // The holder's name is not enough.
        let mut impostor = op("a");
        assert_eq!(
            lease.authorize(&mut impostor).unwrap_err().error,
            "lease_required"
        );
        impostor.lease_id = Some(new_token());
        assert_eq!(
            lease.authorize(&mut impostor).unwrap_err().error,
            "lease_held"
        );
        let mut b = op("b");
        assert!(lease.acquire(&mut b, false).is_err());
        assert_eq!(lease.acquire(&mut b, true).unwrap().0, Some("a".into()));
        assert_eq!(lease.info().holder.as_deref(), Some("b"));
        assert_eq!(lease.authorize(&mut a).unwrap_err().error, "lease_held");
        assert!(!lease.heartbeat(&id));
        let mut viewer = Actor {
            role: Role::Viewer,
            ..op("v")
        };
        assert_eq!(
            lease.authorize(&mut viewer).unwrap_err().error,
            "unauthorized"
        );
        assert!(lease.release(&a).is_err());
        assert!(lease.release(&b).unwrap());
        // A stale id while the lease is free: 409, the same code; no id at all: 401.
        let stale = lease.authorize(&mut b).unwrap_err();
        assert_eq!(
            (stale.status.as_u16(), stale.error),
            (409, "lease_required")
        );
        let held_elsewhere = {
            lease.acquire(&mut op("c"), false).unwrap();
            lease.authorize(&mut b).unwrap_err()
        };
        assert_eq!(
            (held_elsewhere.status.as_u16(), held_elsewhere.error),
            (409, "lease_held")
        );
        let none = lease.release(&op("d")).unwrap_err();
        assert_eq!((none.status.as_u16(), none.error), (401, "lease_required"));
    }

    #[test]
    fn a_session_takes_a_free_lease_and_keeps_its_id() {
        let lease = Lease::new(Duration::from_secs(5));
        let mut s = Actor {
            takes_free_lease: true,
            ..op("browser-1")
        };
        lease.authorize(&mut s).unwrap();
        assert!(lease.heartbeat(s.lease_id.as_deref().unwrap()));
    }

    #[test]
    fn silent_holders_lapse() {
        let lease = Lease::new(Duration::from_millis(1));
        lease.acquire(&mut op("a"), false).unwrap();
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
