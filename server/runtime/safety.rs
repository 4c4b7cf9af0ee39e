//! Faults and the current limit in the driver path.
//!
//! A fault latches: the coils are zeroed at once and stay at zero, whatever the mode, until an
//! operator resets. [`LimitedCoils`] wraps any coil driver so that no command beyond the limit
//! (or not a finite number) ever reaches it, and zeroes the coils when dropped, so every exit
//! path of the loop leaves them off.

use serde::Serialize;

use crate::physics::Currents;
use crate::rig::{check_currents, CoilDriver, RigError};

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, utoipa::ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum FaultKind {
    /// An operator pressed the emergency stop.
    EmergencyStop,
    /// The camera stopped delivering frames.
    CameraFailed,
    /// The coil driver refused or failed a command.
    CoilDriverFailed,
    /// The bead was lost while driving for longer than `loop.lost_track_limit_s`.
    TrackLost,
    /// Processing overran the loop period `loop.overrun_limit` times in a row.
    LoopOverrun,
    /// The operator holding the lease stopped sending heartbeats.
    OperatorLost,
}

/// A latched fault and why.
#[derive(Clone, Debug, PartialEq, Serialize, utoipa::ToSchema)]
pub struct Fault {
    pub kind: FaultKind,
    pub message: String,
    /// Loop time it latched [s].
    pub time_s: f64,
}

/// A coil driver behind the current limit; zeroes the coils when dropped.
pub struct LimitedCoils {
    inner: Box<dyn CoilDriver>,
    limit_a: f64,
    applied: Currents,
}

impl LimitedCoils {
    pub fn new(inner: Box<dyn CoilDriver>, limit_a: f64) -> Self {
        LimitedCoils {
            inner,
            limit_a,
            applied: Currents::ZERO,
        }
    }

    /// The last currents the driver accepted [A].
    pub fn applied(&self) -> Currents {
        self.applied
    }

    pub fn limit_a(&self) -> f64 {
        self.limit_a
    }
}

impl CoilDriver for LimitedCoils {
    fn apply(&mut self, currents: &Currents) -> Result<(), RigError> {
        check_currents(currents, self.limit_a)?;
        self.inner.apply(currents)?;
        self.applied = *currents;
        Ok(())
    }

    fn safe_off(&mut self) -> Result<(), RigError> {
        self.applied = Currents::ZERO;
        self.inner.safe_off()
    }
}

impl Drop for LimitedCoils {
    fn drop(&mut self) {
        // Best effort: a driver that cannot be reached any more has its own watchdog.
        let _ = self.inner.safe_off();
    }
}
