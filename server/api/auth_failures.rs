//! Failed authentication, limited per client address (issue 11 item 5): after
//! `server.max_failed_auth_per_min` wrong tokens from one address within a minute, requests from
//! it that carry a token are refused with 429 until that minute is over, so a token cannot be
//! guessed at the speed of the network. Requests without a token (viewers) are never held back.

use std::collections::HashMap;
use std::net::IpAddr;
use std::sync::Mutex;
use std::time::{Duration, Instant};

const WINDOW: Duration = Duration::from_secs(60);

/// Marks a response that refused a wrong operator token (set by [`super::error::ApiError`]).
#[derive(Clone, Copy, Debug)]
pub struct AuthFailed;

pub struct AuthFailures {
    limit: u32,
    /// Per address: failures in the window, and when the window started.
    seen: Mutex<HashMap<Option<IpAddr>, (u32, Instant)>>,
}

impl AuthFailures {
    pub fn new(limit_per_min: u32) -> AuthFailures {
        AuthFailures {
            limit: limit_per_min,
            seen: Mutex::new(HashMap::new()),
        }
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, HashMap<Option<IpAddr>, (u32, Instant)>> {
        self.seen.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// How long `address` must still wait, when it has used up its failures.
    pub fn blocked(&self, address: Option<IpAddr>) -> Option<Duration> {
        self.blocked_at(address, Instant::now())
    }

    fn blocked_at(&self, address: Option<IpAddr>, now: Instant) -> Option<Duration> {
        let seen = self.lock();
        let (count, since) = seen.get(&address)?;
        let left = WINDOW.checked_sub(now.duration_since(*since))?;
        (*count >= self.limit && !left.is_zero()).then_some(left)
    }

    /// One more wrong token from `address`.
    pub fn record(&self, address: Option<IpAddr>) {
        self.record_at(address, Instant::now())
    }

    fn record_at(&self, address: Option<IpAddr>, now: Instant) {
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
        let a: Option<IpAddr> = Some("10.0.0.9".parse().unwrap());
        let t0 = Instant::now();
        for _ in 0..3 {
            assert!(f.blocked_at(a, t0).is_none());
            f.record_at(a, t0);
        }
        assert!(f.blocked_at(a, t0 + Duration::from_secs(1)).is_some());
        assert!(f.blocked_at(None, t0).is_none(), "others are not");
        assert!(f.blocked_at(a, t0 + WINDOW).is_none(), "a new minute");
    }
}
