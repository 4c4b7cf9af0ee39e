//! The safety gate: the one path from every producer of currents to the coil driver.
//!
//! An industrial emergency stop acts on the power stage, not through the application's queue.
//! Here the coil driver lives inside a [`SafetyGate`] that the control loop and the API both
//! hold. The loop writes currents through it ([`GatedCoils`]); [`SafetyGate::trip`] is called
//! from wherever the stop is asked for (an HTTP request, a signal handler, a crashed loop) and
//! calls the driver's `safe_off` on that thread at once: it waits at most for one write already
//! under way (one SET exchange on the serial driver), never for a tick, a camera or a command
//! queue. From then on every non-zero write is refused until [`SafetyGate::reset`]; zero always
//! passes.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Instant;

use super::safety::FaultKind;
use crate::physics::Currents;
use crate::rig::{CoilDriver, RigError};

struct GateInner {
    driver: Mutex<Box<dyn CoilDriver>>,
    tripped: AtomicBool,
    /// Why, and as which fault the loop latches it.
    reason: Mutex<(FaultKind, String)>,
}

/// The gate in front of the coil driver. Cheap to clone; every clone is the same gate.
#[derive(Clone)]
pub struct SafetyGate {
    inner: Arc<GateInner>,
}

/// What a trip did.
#[derive(Clone, Debug, PartialEq)]
pub struct StopReport {
    /// The driver confirmed zero (its `safe_off` returned Ok).
    pub coils_zero: bool,
    /// Why it could not zero, when it could not.
    pub error: Option<RigError>,
    /// From the call to the driver's answer [ms].
    pub latency_ms: f64,
}

impl SafetyGate {
    pub fn new(driver: Box<dyn CoilDriver>) -> Self {
        SafetyGate {
            inner: Arc::new(GateInner {
                driver: Mutex::new(driver),
                tripped: AtomicBool::new(false),
                reason: Mutex::new((FaultKind::EmergencyStop, String::new())),
            }),
        }
    }

    fn driver(&self) -> MutexGuard<'_, Box<dyn CoilDriver>> {
        // A panic while writing leaves a driver behind that can still be told to zero.
        self.inner.driver.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Refuse every later non-zero write and zero the coils now, on the calling thread (an
    /// emergency stop).
    pub fn trip(&self, reason: &str) -> StopReport {
        self.trip_as(FaultKind::EmergencyStop, reason)
    }

    /// [`trip`](Self::trip), latched by the loop as `kind` (the lease watchdog's dead-man is
    /// an operator-lost fault, not an e-stop).
    pub fn trip_as(&self, kind: FaultKind, reason: &str) -> StopReport {
        let started = Instant::now();
        {
            let mut r = self.inner.reason.lock().unwrap_or_else(|e| e.into_inner());
            if !self.inner.tripped.load(Ordering::SeqCst) {
                *r = (kind, reason.to_string());
            }
            // Set under the reason's lock and before the driver's: a write that takes the
            // driver after this point is refused.
            self.inner.tripped.store(true, Ordering::SeqCst);
        }
        let result = self.driver().safe_off();
        let latency_ms = started.elapsed().as_secs_f64() * 1e3;
        match &result {
            Ok(()) => tracing::warn!(reason, latency_ms, "safety gate tripped: coils zero"),
            Err(e) => {
                tracing::error!(reason, error = %e, "safety gate tripped but the coils did not confirm zero")
            }
        }
        StopReport {
            coils_zero: result.is_ok(),
            error: result.err(),
            latency_ms,
        }
    }

    /// Why the gate is closed, while it is.
    pub fn tripped(&self) -> Option<String> {
        self.tripped_as().map(|(_, reason)| reason)
    }

    /// Why the gate is closed and as which fault, while it is.
    pub fn tripped_as(&self) -> Option<(FaultKind, String)> {
        if self.inner.tripped.load(Ordering::SeqCst) {
            Some(
                self.inner
                    .reason
                    .lock()
                    .unwrap_or_else(|e| e.into_inner())
                    .clone(),
            )
        } else {
            None
        }
    }

    /// Open the gate again (an operator's reset, through the loop once its faults are cleared).
    pub fn reset(&self) {
        let _r = self.inner.reason.lock().unwrap_or_else(|e| e.into_inner());
        self.inner.tripped.store(false, Ordering::SeqCst);
    }

    /// The driver seen through the gate, for the loop.
    pub fn coils(&self) -> GatedCoils {
        GatedCoils { gate: self.clone() }
    }
}

/// The coil driver behind the gate: non-zero writes are refused while it is tripped.
pub struct GatedCoils {
    gate: SafetyGate,
}

impl CoilDriver for GatedCoils {
    fn apply(&mut self, currents: &Currents) -> Result<(), RigError> {
        let mut driver = self.gate.driver();
        if *currents != Currents::ZERO {
            if let Some(reason) = self.gate.tripped() {
                return Err(RigError::Stopped { reason });
            }
        }
        driver.apply(currents)
    }

    fn safe_off(&mut self) -> Result<(), RigError> {
        self.gate.driver().safe_off()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Default)]
    struct Recorder {
        last: Arc<Mutex<Option<Currents>>>,
    }

    impl CoilDriver for Recorder {
        fn apply(&mut self, c: &Currents) -> Result<(), RigError> {
            *self.last.lock().unwrap() = Some(*c);
            Ok(())
        }
        fn safe_off(&mut self) -> Result<(), RigError> {
            *self.last.lock().unwrap() = Some(Currents::ZERO);
            Ok(())
        }
    }

    #[test]
    fn a_trip_zeroes_and_refuses_writes_until_reset() {
        let rec = Recorder::default();
        let last = rec.last.clone();
        let gate = SafetyGate::new(Box::new(rec));
        let mut coils = gate.coils();
        let on = Currents([0.1, 0.0, 0.0, 0.0]);
        coils.apply(&on).unwrap();
        let report = gate.trip("test");
        assert!(report.coils_zero);
        assert_eq!(*last.lock().unwrap(), Some(Currents::ZERO));
        assert!(matches!(coils.apply(&on), Err(RigError::Stopped { .. })));
        coils.apply(&Currents::ZERO).unwrap();
        assert_eq!(gate.tripped().as_deref(), Some("test"));
        gate.reset();
        coils.apply(&on).unwrap();
        assert_eq!(*last.lock().unwrap(), Some(on));
    }
}
