//! Progress watch for the potential field: a bead that stays within `distance_um` of where it was
//! for `window_s` while it has not arrived is stuck (thesis Part II Fig. 14: "the particle will get
//! stuck in the potential field and will be unable to reach its target"). O(1) per tick.
//!
//! Pure: imports nothing from tokio, axum, serialport or wgpu.

use crate::geometry::RigPointUm;

#[derive(Clone, Debug, PartialEq)]
pub struct StuckDetector {
    /// How long without progress counts as stuck [s].
    pub window_s: f64,
    /// Progress means leaving a circle of this radius [um].
    pub distance_um: f64,
    anchor: Option<(RigPointUm, f64)>,
}

impl StuckDetector {
    pub fn new(window_s: f64, distance_um: f64) -> Self {
        StuckDetector {
            window_s,
            distance_um,
            anchor: None,
        }
    }

    /// Forget the history (after a new goal, a replan or an escape).
    pub fn reset(&mut self) {
        self.anchor = None;
    }

    /// Feed one position; true when the bead has made no progress for `window_s`.
    pub fn update(&mut self, position_um: RigPointUm, time_s: f64) -> bool {
        match self.anchor {
            Some((p, t0)) if (position_um - p).norm() <= self.distance_um && time_s >= t0 => {
                time_s - t0 >= self.window_s
            }
            _ => {
                self.anchor = Some((position_um, time_s));
                false
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stuck_only_without_progress() {
        let mut s = StuckDetector::new(2.0, 10.0);
        let p = RigPointUm::new;
        assert!(!s.update(p(0.0, 0.0), 0.0));
        assert!(!s.update(p(5.0, 0.0), 1.9));
        assert!(s.update(p(-5.0, 0.0), 2.0));
        // Moving on re-anchors.
        assert!(!s.update(p(30.0, 0.0), 2.1));
        assert!(!s.update(p(31.0, 0.0), 3.0));
    }
}
