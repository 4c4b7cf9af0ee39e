//! The thesis's baseline velocity (Part II section II-D): filter the positions with a moving
//! average of N samples, then differentiate. Equivalent to `(p_k - p_{k-N}) / (N dt)`: the
//! noise falls as 1/N but the estimate describes the bead about N dt / 2 ago.
//!
//! Pure: imports nothing from tokio, axum, serialport or wgpu.

use std::collections::VecDeque;

use nalgebra::Vector2;

pub struct MovingAverageVelocity {
    window: usize,
    /// (time [s], position [um]), newest last; at most window + 1 samples.
    samples: VecDeque<(f64, Vector2<f64>)>,
}

impl MovingAverageVelocity {
    /// Average over `window` samples (at least 1: plain differentiation).
    pub fn new(window: usize) -> Self {
        let window = window.max(1);
        MovingAverageVelocity {
            window,
            samples: VecDeque::with_capacity(window + 1),
        }
    }

    /// Add a position [um] at `time_s`; the velocity [um/s] once enough samples are in.
    pub fn push(&mut self, time_s: f64, position_um: Vector2<f64>) -> Option<Vector2<f64>> {
        if !(time_s.is_finite() && position_um.x.is_finite() && position_um.y.is_finite()) {
            return None;
        }
        self.samples.push_back((time_s, position_um));
        while self.samples.len() > self.window + 1 {
            self.samples.pop_front();
        }
        if self.samples.len() < self.window + 1 {
            return None;
        }
        // (MA_k - MA_{k-1}) / dt = (p_k - p_{k-N}) / (t_k - t_{k-N}).
        let (t0, p0) = self.samples[0];
        let (t1, p1) = self.samples[self.window];
        let dt = t1 - t0;
        (dt > 0.0).then(|| (p1 - p0) / dt)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exact_on_a_straight_line() {
        let mut ma = MovingAverageVelocity::new(3);
        let mut last = None;
        for k in 0..10 {
            let t = k as f64 * 0.1;
            last = ma.push(t, Vector2::new(5.0 * t, -2.0 * t));
        }
        let v = last.unwrap();
        assert!((v - Vector2::new(5.0, -2.0)).norm() < 1e-9);
    }
}
