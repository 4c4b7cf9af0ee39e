//! What every test module may share: waiting for a condition (never for a fixed time), and the
//! one setting that keeps a busy machine from failing tests that do not test it.
//!
//! The rule (tests/README.md): a test asserts outcomes, never a rate, a latency or a duration,
//! and it never sleeps to let something happen. It waits for the condition, with [`DEADLINE`]
//! as the overall bound: that bound only decides how long a broken run takes to fail.

use std::time::{Duration, Instant};

use microsteer::config::Config;

/// How long any wait may take before the test fails: generous, so that a slow or busy machine
/// makes a test slower, never failing.
pub const DEADLINE: Duration = Duration::from_secs(60);

/// The pause between two polls of a condition (not a wait for anything by itself).
const POLL: Duration = Duration::from_millis(5);

/// Poll `probe` until it returns `Some`, and return that; panic naming `what` after
/// [`DEADLINE`].
pub fn wait_until<T>(what: &str, mut probe: impl FnMut() -> Option<T>) -> T {
    let deadline = Instant::now() + DEADLINE;
    loop {
        if let Some(v) = probe() {
            return v;
        }
        assert!(
            Instant::now() < deadline,
            "gave up after {DEADLINE:?} waiting for {what}"
        );
        std::thread::sleep(POLL);
    }
}

/// Run `f` on its own thread and return its result; panic naming `what` if it has not returned
/// after [`DEADLINE`]: for "returns, and does not hang" without asserting how fast.
pub fn returns<T: Send + 'static>(what: &str, f: impl FnOnce() -> T + Send + 'static) -> T {
    let (tx, rx) = std::sync::mpsc::channel();
    let worker = std::thread::spawn(move || {
        let _ = tx.send(f());
    });
    match rx.recv_timeout(DEADLINE) {
        Ok(v) => v,
        // The sender went away without a value: `f` panicked; pass its panic on.
        Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => match worker.join() {
            Err(panic) => std::panic::resume_unwind(panic),
            Ok(()) => unreachable!("{what}: the worker ended without a result"),
        },
        Err(std::sync::mpsc::RecvTimeoutError::Timeout) => {
            panic!("{what} did not return within {DEADLINE:?}")
        }
    }
}

/// Overruns never latch a fault: the tick measures its own processing on the wall clock, and a
/// debug build on a busy machine overruns without anything being wrong with what the test
/// checks. (Until the tick takes its time as an argument, this is the only way to keep machine
/// speed out of a loop test.) Likewise a camera frame that a starved machine renders late: the
/// deadline has its own test (`safety::a_stalled_camera_…`), which sets it back.
pub fn tolerate_overruns(config: &mut Config) {
    config.control_loop.overrun_limit = 10_000;
    config.control_loop.frame_deadline_ms = 5_000;
}
