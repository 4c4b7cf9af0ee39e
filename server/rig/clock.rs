//! Time for the loop: real-time paced for the dashboard, virtual for tests and experiments.
//!
//! The twin's physics always advances in exact tick lengths on its own simulated time, so a run
//! is the same bit for bit under either clock; the clock only decides whether the loop waits for
//! the wall to catch up.

use std::time::{Duration, Instant};

pub trait Clock: Send {
    /// Seconds since the clock started.
    fn now_s(&self) -> f64;
    /// Return once `t_s` has come: sleeps on the wall clock, jumps on the virtual one.
    fn wait_until_s(&mut self, t_s: f64);
}

/// The wall clock, for the real rig and the paced twin.
#[derive(Clone, Debug)]
pub struct WallClock {
    start: Instant,
}

impl WallClock {
    pub fn new() -> Self {
        WallClock {
            start: Instant::now(),
        }
    }
}

impl Default for WallClock {
    fn default() -> Self {
        Self::new()
    }
}

impl Clock for WallClock {
    fn now_s(&self) -> f64 {
        self.start.elapsed().as_secs_f64()
    }

    /// Sleeps until shortly before `t_s`, then yields in a loop until it: an OS sleep wakes a
    /// millisecond or more late on a busy machine, and the loop's period jitter is what that
    /// lateness is.
    fn wait_until_s(&mut self, t_s: f64) {
        let remaining = t_s - self.now_s();
        if remaining > SPIN_S {
            std::thread::sleep(Duration::from_secs_f64(remaining - SPIN_S));
        }
        while self.now_s() < t_s {
            std::thread::yield_now();
        }
    }
}

/// How long before a deadline the wall clock stops sleeping and yields instead [s].
const SPIN_S: f64 = 2e-3;

/// A clock that moves only when waited on: as fast as possible, and the same every run.
#[derive(Clone, Debug, Default)]
pub struct VirtualClock {
    now_s: f64,
}

impl VirtualClock {
    pub fn new() -> Self {
        VirtualClock { now_s: 0.0 }
    }
}

impl Clock for VirtualClock {
    fn now_s(&self) -> f64 {
        self.now_s
    }

    fn wait_until_s(&mut self, t_s: f64) {
        if t_s > self.now_s {
            self.now_s = t_s;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn virtual_clock_jumps_and_never_goes_back() {
        let mut c = VirtualClock::new();
        c.wait_until_s(2.5);
        assert_eq!(c.now_s(), 2.5);
        c.wait_until_s(1.0);
        assert_eq!(c.now_s(), 2.5);
    }

    #[test]
    fn wall_clock_waits() {
        let mut c = WallClock::new();
        let target = c.now_s() + 0.02;
        c.wait_until_s(target);
        assert!(c.now_s() >= target);
    }
}
