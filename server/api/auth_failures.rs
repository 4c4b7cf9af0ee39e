//! Failed authentication, limited per client network (issue 11 item 5, issue 24 item 2): after
//! `server.max_failed_auth_per_min` wrong tokens from one network ([`ClientKey`]) within a
//! minute, its requests that carry a *wrong* token are refused with 429 until that minute is
//! over. The right token always passes (a flood of guesses from the operator's own machine must
//! not lock the operator out of the e-stop), and requests without a token (viewers) are never
//! held back. The token's strength is what stops guessing: at least 16 characters
//! (`server.operator_token`), 128 random bits when `serve` makes it; this limit keeps the
//! guesses out of the logs and the server's time.

use std::collections::HashMap;
use std::sync::Mutex;
use std::time::{Duration, Instant};

use super::client_key::ClientKey;

const WINDOW: Duration = Duration::from_secs(60);

/// Marks a response that refused a wrong operator token (set by [`super::error::ApiError`]).
#[derive(Clone, Copy, Debug)]
pub struct AuthFailed;

pub struct AuthFailures {
    limit: u32,
    /// Per address: failures in the window, and when the window started.
    seen: Mutex<HashMap<ClientKey, (u32, Instant)>>,
}

impl AuthFailures {
    pub fn new(limit_per_min: u32) -> AuthFailures {
        AuthFailures {
            limit: limit_per_min,
            seen: Mutex::new(HashMap::new()),
        }
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, HashMap<ClientKey, (u32, Instant)>> {
        self.seen.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// How long `address` must still wait, when it has used up its failures.
    pub fn blocked(&self, address: ClientKey) -> Option<Duration> {
        self.blocked_at(address, Instant::now())
    }

    fn blocked_at(&self, address: ClientKey, now: Instant) -> Option<Duration> {
        let seen = self.lock();
        let (count, since) = seen.get(&address)?;
        let left = WINDOW.checked_sub(now.duration_since(*since))?;
        (*count >= self.limit && !left.is_zero()).then_some(left)
    }

    /// One more wrong token from `address`.
    pub fn record(&self, address: ClientKey) {
        self.record_at(address, Instant::now())
    }

    fn record_at(&self, address: ClientKey, now: Instant) {
        let mut seen = self.lock();
        if seen.len() > 4096 {
            seen.retain(|_, (_, since)| now.duration_since(*since) < WINDOW);
        }
        let entry = seen.entry(address).or_insert((0, now));
        if now.duration_since(entry.1) >= WINDOW {
            *entry = (0, now);
        }
        entry.0 += 1;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_address_is_held_back_after_its_failures_until_the_minute_is_over() {
        let f = AuthFailures::new(3);
        let a = ClientKey::of(Some("10.0.0.9".parse().unwrap()));
        let t0 = Instant::now();
        for _ in 0..3 {
            assert!(f.blocked_at(a, t0).is_none());
            f.record_at(a, t0);
        }
        assert!(f.blocked_at(a, t0 + Duration::from_secs(1)).is_some());
        assert!(
            f.blocked_at(ClientKey::Loopback, t0).is_none(),
            "others are not"
        );
        assert!(f.blocked_at(a, t0 + WINDOW).is_none(), "a new minute");
    }
}
