//! The field self-calibration's excitation in the loop (issue 26, item 3): currents applied in
//! place of the controller's demand, and the tracker's own measurement of the steered bead
//! (not the estimator's, which leans on the very force model being calibrated).
//! `control::field_excitation` says which currents when; a driver (the twin's,
//! `experiments::field_run`) calls these between ticks.

use nalgebra::Vector2;

use super::commands::CommandError;
use super::loop_core::LoopCore;
use crate::physics::Currents;

impl LoopCore {
    /// Apply `currents` instead of the controller's demand while the loop holds or follows
    /// (`None`: the controller again). Refused beyond `coils.max_current_a` (naming the coil)
    /// or when the loop may not drive; the limit, the faults and a lost bead still zero them.
    pub fn set_excitation(&mut self, currents: Option<Currents>) -> Result<(), CommandError> {
        if let Some(c) = currents {
            c.check_limit(self.config.coils.max_current_a)
                .map_err(|e| CommandError::invalid("currents_a", e.to_string()))?;
            self.may_drive()?;
        }
        self.steering.set_excitation(currents);
        Ok(())
    }

    /// Where the tracker measured the steered bead in the last frame, in the rig frame [um];
    /// `None` while it is lost or not yet found.
    pub fn measured_position_um(&self) -> Option<Vector2<f64>> {
        let t = &self.tracking;
        let transform = self.calibration.transform;
        t.last_detection
            .filter(|_| t.lost_since_s.is_none())
            .map(|d| d.position_um(&transform))
    }
}
