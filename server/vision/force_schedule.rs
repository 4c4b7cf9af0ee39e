//! [`ForceSchedule`]: which force acts on the bead when, given that a command acts
//! `estimator.actuation_delay_s` after the exposure of the frame it answers.
//!
//! On a real rig a command computed from a frame reaches the bead one camera readout, the
//! processing, the serial link and the amplifiers later (the harder twin: one frame plus 5 ms).
//! An estimator that assumes the command acts at once predicts a start or a stop one delay
//! early: at 400 um/s and 38 ms that is 15 um, far outside its gate, so it refuses the true
//! position as an outlier and the loop reports the bead lost. Predicting with the force that
//! really acts over each part of the frame interval removes that error; predicting on to when
//! the next command acts gives the controller the state it will act on (a Smith predictor).
//!
//! Pure: nalgebra only.

use std::collections::VecDeque;

use nalgebra::Vector2;

use super::KalmanEstimator;

/// The forces commanded, each with the time from which it acts [s, loop time].
#[derive(Clone, Debug, Default)]
pub struct ForceSchedule {
    /// (acts from [s], force [N]), in time order.
    entries: VecDeque<(f64, Vector2<f64>)>,
}

/// Sub-steps shorter than this are merged into the next [s]: the estimator wants `dt > 0`.
const SHORTEST_STEP_S: f64 = 1e-9;

impl ForceSchedule {
    /// `force_n` acts from `from_s` on, replacing anything planned from then (a later command
    /// can never act before an earlier one: the link is first-in, first-out).
    pub fn command(&mut self, from_s: f64, force_n: Vector2<f64>) {
        while self.entries.back().is_some_and(|&(t, _)| t >= from_s) {
            self.entries.pop_back();
        }
        self.entries.push_back((from_s, force_n));
    }

    /// Nothing acts from now on, at once (the coils were zeroed past the delay: the safe stop).
    pub fn stop_now(&mut self) {
        self.entries.clear();
    }

    /// The force acting at `time_s` (zero before the first command).
    pub fn acting_at(&self, time_s: f64) -> Vector2<f64> {
        self.entries
            .iter()
            .rev()
            .find(|&&(t, _)| t <= time_s)
            .map_or(Vector2::zeros(), |&(_, f)| f)
    }

    /// The pieces of `[from_s, to_s]` over which one force acts: (force [N], duration [s]).
    pub fn pieces(&self, from_s: f64, to_s: f64) -> Vec<(Vector2<f64>, f64)> {
        let mut out = Vec::new();
        let mut at = from_s;
        let mut force = self.acting_at(from_s);
        for &(t, f) in self
            .entries
            .iter()
            .filter(|&&(t, _)| t > from_s && t < to_s)
        {
            if t - at > SHORTEST_STEP_S {
                out.push((force, t - at));
                at = t;
            }
            force = f;
        }
        if to_s - at > SHORTEST_STEP_S {
            out.push((force, to_s - at));
        } else if let Some(last) = out.last_mut() {
            last.1 += (to_s - at).max(0.0);
        }
        out
    }

    /// Forget what acted before `time_s` except the force acting then.
    pub fn forget_before(&mut self, time_s: f64) {
        while self.entries.len() > 1 && self.entries[1].0 <= time_s {
            self.entries.pop_front();
        }
    }

    /// Advance `estimator` from `from_s` to `to_s` with the forces acting in between.
    pub fn predict(
        &self,
        estimator: &mut KalmanEstimator,
        from_s: f64,
        to_s: f64,
    ) -> Result<(), super::EstimatorError> {
        for (force, dt) in self.pieces(from_s, to_s) {
            estimator.predict(force, dt)?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn f(x: f64) -> Vector2<f64> {
        Vector2::new(x, 0.0)
    }

    #[test]
    fn splits_an_interval_where_a_delayed_command_starts_to_act() {
        let mut s = ForceSchedule::default();
        s.command(0.0 + 0.038, f(1.0));
        s.command(0.033 + 0.038, f(2.0));
        // Frame interval [0.033, 0.067]: zero until 0.038, then the first command.
        let p = s.pieces(0.033, 0.067);
        assert_eq!(p.len(), 2);
        assert_eq!(p[0].0, f(0.0));
        assert!((p[0].1 - 0.005).abs() < 1e-12);
        assert_eq!(p[1].0, f(1.0));
        assert!((p[1].1 - 0.029).abs() < 1e-12);
        // Whole lengths add up to the interval.
        let total: f64 = s.pieces(0.0, 0.2).iter().map(|p| p.1).sum();
        assert!((total - 0.2).abs() < 1e-12);
        assert_eq!(s.acting_at(0.1), f(2.0));
    }

    #[test]
    fn a_later_command_replaces_what_was_planned_from_its_time_and_stop_is_at_once() {
        let mut s = ForceSchedule::default();
        s.command(0.1, f(1.0));
        s.command(0.2, f(2.0));
        s.command(0.15, f(3.0));
        assert_eq!(s.acting_at(0.25), f(3.0));
        s.forget_before(0.3);
        assert_eq!(s.acting_at(0.3), f(3.0));
        s.stop_now();
        assert_eq!(s.acting_at(0.3), f(0.0));
    }
}
