//! The loop shell's clocks for stage timings, and loop period statistics over a sliding window.
//!
//! The tick itself decides nothing by the clock: a [`TickClock`] only feeds the timings that
//! telemetry reports, so a run under [`NoTickClock`] (virtual time) decides exactly as one under
//! [`WallTickClock`].

use std::collections::VecDeque;
use std::time::{Instant, SystemTime, UNIX_EPOCH};

/// Where stage timings come from.
pub trait TickClock {
    /// Monotonic seconds since some start.
    fn monotonic_s(&self) -> f64;
    /// Wall-clock time, Unix epoch [ms] (when a frame reached the loop, for end-to-end latency).
    fn unix_ms(&self) -> f64;
}

/// The wall clock: the loop shell's.
#[derive(Clone, Copy, Debug)]
pub struct WallTickClock {
    start: Instant,
}

impl WallTickClock {
    pub fn new() -> Self {
        WallTickClock {
            start: Instant::now(),
        }
    }
}

impl Default for WallTickClock {
    fn default() -> Self {
        Self::new()
    }
}

impl TickClock for WallTickClock {
    fn monotonic_s(&self) -> f64 {
        self.start.elapsed().as_secs_f64()
    }

    fn unix_ms(&self) -> f64 {
        SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map_or(0.0, |d| d.as_secs_f64() * 1e3)
    }
}

/// No clock: every reading is zero (virtual-time runs, tests).
#[derive(Clone, Copy, Debug, Default)]
pub struct NoTickClock;

impl TickClock for NoTickClock {
    fn monotonic_s(&self) -> f64 {
        0.0
    }

    fn unix_ms(&self) -> f64 {
        0.0
    }
}

/// The last `capacity` loop periods [s].
#[derive(Clone, Debug)]
pub struct PeriodStats {
    periods_s: VecDeque<f64>,
    capacity: usize,
    nominal_s: f64,
}

impl PeriodStats {
    pub fn new(nominal_s: f64, capacity: usize) -> Self {
        PeriodStats {
            periods_s: VecDeque::with_capacity(capacity),
            capacity,
            nominal_s,
        }
    }

    pub fn push(&mut self, period_s: f64) {
        if self.periods_s.len() == self.capacity {
            self.periods_s.pop_front();
        }
        self.periods_s.push_back(period_s);
    }

    fn quantile(sorted: &[f64], q: f64) -> f64 {
        if sorted.is_empty() {
            return 0.0;
        }
        let k = ((sorted.len() - 1) as f64 * q).round() as usize;
        sorted[k.min(sorted.len() - 1)]
    }

    /// (p50, p99 of the period, p99 of |period - nominal|, ticks per second), all in ms but fps.
    pub fn summary(&self) -> (f64, f64, f64, f64) {
        let mut p: Vec<f64> = self.periods_s.iter().copied().collect();
        p.sort_by(f64::total_cmp);
        let mut j: Vec<f64> = p.iter().map(|x| (x - self.nominal_s).abs()).collect();
        j.sort_by(f64::total_cmp);
        let total: f64 = p.iter().sum();
        let fps = if total > 0.0 {
            p.len() as f64 / total
        } else {
            0.0
        };
        (
            Self::quantile(&p, 0.5) * 1e3,
            Self::quantile(&p, 0.99) * 1e3,
            Self::quantile(&j, 0.99) * 1e3,
            fps,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_and_rate() {
        let mut s = PeriodStats::new(0.01, 100);
        for k in 0..100 {
            s.push(if k == 99 { 0.02 } else { 0.01 });
        }
        let (p50, p99, j99, fps) = s.summary();
        assert!((p50 - 10.0).abs() < 1e-9);
        assert!((p99 - 10.0).abs() < 1e-9 || (p99 - 20.0).abs() < 1e-9);
        assert!(j99 <= 10.0 + 1e-9);
        assert!((fps - 100.0 / 1.01).abs() < 1e-6);
    }
}
