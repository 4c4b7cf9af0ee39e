//! Command rate limits (issue 11 item 3, issue 24 item 2): a token bucket per [`Budget`],
//! refilled at `server.command_rate_per_s` and holding two seconds' worth, so one busy script
//! cannot fill the loop's command queue ahead of everyone else.
//!
//! A budget is charged only once the request is identified and authorised
//! ([`super::actions::perform`]), and it is the lease holder's own (by lease id, which only the
//! holder knows), an operator's network or an anonymous network — never a label the client
//! chose, so nobody can spend another's budget. The stops (e-stop, hold, idle, releasing the
//! lease) are never limited.

use std::collections::HashMap;
use std::sync::Mutex;
use std::time::Instant;

use super::auth::Budget;

/// Buckets kept at most; past this, those idle for a minute are forgotten.
const MAX_CLIENTS: usize = 4096;

struct Bucket {
    tokens: f64,
    at: Instant,
}

pub struct RateLimiter {
    rate_per_s: f64,
    burst: f64,
    buckets: Mutex<HashMap<Budget, Bucket>>,
}

impl RateLimiter {
    pub fn new(rate_per_s: f64) -> RateLimiter {
        RateLimiter {
            rate_per_s,
            burst: 2.0 * rate_per_s,
            buckets: Mutex::new(HashMap::new()),
        }
    }

    /// Take one command's token from `budget`; `false` when its bucket is empty.
    pub fn allow(&self, budget: &Budget) -> bool {
        self.allow_at(budget, Instant::now())
    }

    fn allow_at(&self, budget: &Budget, now: Instant) -> bool {
        let mut buckets = self.buckets.lock().unwrap_or_else(|e| e.into_inner());
        if buckets.len() >= MAX_CLIENTS && !buckets.contains_key(budget) {
            buckets.retain(|_, b| now.duration_since(b.at).as_secs_f64() < 60.0);
        }
        let bucket = buckets.entry(budget.clone()).or_insert(Bucket {
            tokens: self.burst,
            at: now,
        });
        let refill = now.duration_since(bucket.at).as_secs_f64() * self.rate_per_s;
        bucket.tokens = (bucket.tokens + refill).min(self.burst);
        bucket.at = now;
        if bucket.tokens >= 1.0 {
            bucket.tokens -= 1.0;
            true
        } else {
            false
        }
    }

    pub fn rate_per_s(&self) -> f64 {
        self.rate_per_s
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    #[test]
    fn a_burst_passes_then_the_rate_and_budgets_are_apart() {
        use super::super::client_key::ClientKey;
        let limiter = RateLimiter::new(10.0);
        let a = Budget::Lease("a".into());
        let t0 = Instant::now();
        let passed = (0..50).filter(|_| limiter.allow_at(&a, t0)).count();
        assert_eq!(passed, 20, "two seconds' worth at once");
        assert!(
            limiter.allow_at(&Budget::Anonymous(ClientKey::Loopback), t0),
            "another budget has its own bucket"
        );
        // Half a second later, five more.
        let t1 = t0 + Duration::from_millis(500);
        let passed = (0..50).filter(|_| limiter.allow_at(&a, t1)).count();
        assert_eq!(passed, 5);
    }
}
