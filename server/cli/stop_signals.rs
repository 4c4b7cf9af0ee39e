//! SIGINT and SIGTERM for `serve` (issue 24 item 7), taken by one thread of their own that lives
//! until the process ends, never by the async runtime.
//!
//! Why a thread: a handler on the runtime runs only when a worker is free, and under load that
//! was 60–337 ms after the signal; this thread blocks in `sigwait` (SIGINT and SIGTERM are
//! blocked in every other thread, so only it receives them), runs in the real-time class the
//! loop uses when it may, and trips the safety gate itself, at once.
//!
//! - The first signal zeroes the coils through the gate, then asks the server to stop (HTTP
//!   drains, the loop and the recorder finish), and starts the exit deadline: whatever is still
//!   running [`EXIT_DEADLINE`] after the signal, the process exits then (status 1).
//! - A second signal exits at once, cleanly: with `_exit`, which runs no C++ static destructors
//!   while an encoder thread may still be in OpenCV (`exit` did, and segfaulted 3 of 3 times).
//! - A signal before the loop runs (nothing has driven the coils yet) exits at once.

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use microsteer::runtime::SafetyGate;
use tokio::sync::watch;

/// From the first signal to the process's end, at most.
pub const EXIT_DEADLINE: Duration = Duration::from_secs(3);

/// What the first signal acts on, once the loop runs.
struct Armed {
    gate: SafetyGate,
    stop: watch::Sender<bool>,
}

/// The signal thread's handle.
pub struct StopSignals {
    armed: Arc<Mutex<Option<Armed>>>,
}

/// The wall clock, Unix epoch [ns] (the benchmark compares it with the time it sent a signal).
fn unix_ns() -> u128 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos())
        .unwrap_or(0)
}

/// How long the exit waits for the log queue to reach stderr (a stalled reader of stderr
/// cannot hold the exit longer).
const LOG_DRAIN: Duration = Duration::from_millis(200);

/// End the process now, without destructors (see the module doc), once the log queue is
/// written or [`LOG_DRAIN`] has passed. stdout is not flushed: every line printed to it ended
/// with a newline (written then), and a flush waits for its lock, which a thread blocked on a
/// full pipe holds.
pub fn exit_now(code: i32) -> ! {
    super::log_writer::drain(LOG_DRAIN);
    // SAFETY: _exit(2) ends the process; it takes an integer and has no preconditions.
    unsafe { libc::_exit(code) }
}

#[cfg(unix)]
fn stop_set() -> libc::sigset_t {
    // SAFETY: sigemptyset/sigaddset initialise and fill the set we own on this stack frame.
    unsafe {
        let mut set: libc::sigset_t = std::mem::zeroed();
        libc::sigemptyset(&mut set);
        libc::sigaddset(&mut set, libc::SIGINT);
        libc::sigaddset(&mut set, libc::SIGTERM);
        set
    }
}

#[cfg(unix)]
fn name(signal: i32) -> &'static str {
    match signal {
        libc::SIGINT => "SIGINT",
        libc::SIGTERM => "SIGTERM",
        _ => "a signal",
    }
}

/// Wait for SIGINT or SIGTERM, at most `timeout` (forever with `None`); which one.
#[cfg(unix)]
fn wait_signal(timeout: Option<Duration>) -> Option<i32> {
    let set = stop_set();
    loop {
        let got = match timeout {
            None => {
                let mut signal = 0;
                // SAFETY: `set` is initialised; `signal` is a valid out-pointer.
                let rc = unsafe { libc::sigwait(&set, &mut signal) };
                if rc == 0 {
                    signal
                } else {
                    -1
                }
            }
            Some(t) => {
                let ts = libc::timespec {
                    tv_sec: t.as_secs() as libc::time_t,
                    tv_nsec: t.subsec_nanos() as libc::c_long,
                };
                // SAFETY: `set` and `ts` are initialised; a null siginfo is allowed.
                unsafe { libc::sigtimedwait(&set, std::ptr::null_mut(), &ts) }
            }
        };
        if got > 0 {
            return Some(got);
        }
        let err = std::io::Error::last_os_error();
        match (err.raw_os_error(), timeout) {
            (Some(libc::EINTR), _) => continue,
            (_, Some(_)) => return None,
            // sigwait does not fail on a valid set; be safe and keep waiting.
            (_, None) => continue,
        }
    }
}

impl StopSignals {
    /// Block SIGINT and SIGTERM in the calling thread (every thread it starts from now on
    /// inherits that) and start the signal thread. Call it first, before any other thread.
    #[cfg(unix)]
    pub fn install(priority: u32) -> std::io::Result<StopSignals> {
        let set = stop_set();
        // SAFETY: `set` is initialised; a null old-set pointer is allowed.
        let rc = unsafe { libc::pthread_sigmask(libc::SIG_BLOCK, &set, std::ptr::null_mut()) };
        if rc != 0 {
            return Err(std::io::Error::from_raw_os_error(rc));
        }
        let armed: Arc<Mutex<Option<Armed>>> = Arc::default();
        let seen = armed.clone();
        std::thread::Builder::new()
            .name("stop-signals".into())
            .spawn(move || {
                if priority > 0 {
                    let _ = microsteer::runtime::set_realtime_priority(priority);
                }
                take_signals(&seen)
            })?;
        Ok(StopSignals { armed })
    }

    #[cfg(not(unix))]
    pub fn install(_priority: u32) -> std::io::Result<StopSignals> {
        Ok(StopSignals {
            armed: Arc::default(),
        })
    }

    /// From now on the first signal trips `gate` and sends `true` on `stop`.
    pub fn arm(&self, gate: SafetyGate, stop: watch::Sender<bool>) {
        *self.armed.lock().unwrap_or_else(|e| e.into_inner()) = Some(Armed { gate, stop });
    }
}

/// The signal thread's messages go through the log queue: it must never wait on stderr.
fn log(text: &str) {
    super::log_writer::message(text);
}

#[cfg(unix)]
fn take_signals(armed: &Mutex<Option<Armed>>) -> ! {
    let first = wait_signal(None).unwrap_or(libc::SIGTERM);
    let at = Instant::now();
    let which = name(first);
    let gate = {
        let armed = armed.lock().unwrap_or_else(|e| e.into_inner());
        match armed.as_ref() {
            None => {
                log(&format!("{which} before the control loop started: exiting"));
                exit_now(130);
            }
            Some(a) => {
                let report = a.gate.trip(&format!("shutdown ({which})"));
                let zeroed_ns = unix_ns();
                log(&format!(
                    "{which}: coils zeroed ({}; {:.2} ms; at unix_ns={zeroed_ns}); stopping within {} s (again to exit at once)",
                    if report.coils_zero { "confirmed" } else { "NOT confirmed" },
                    report.latency_ms,
                    EXIT_DEADLINE.as_secs()
                ));
                let _ = a.stop.send(true);
                a.gate.clone()
            }
        }
    };
    match wait_signal(Some(EXIT_DEADLINE.saturating_sub(at.elapsed()))) {
        Some(second) => {
            // Zero again (the first may not have been confirmed); then out, at once.
            let report = gate.trip(&format!("shutdown ({} again)", name(second)));
            log(&format!(
                "{} again: exiting at once (coils {})",
                name(second),
                if report.coils_zero {
                    "zero"
                } else {
                    "NOT confirmed zero"
                }
            ));
            exit_now(130);
        }
        None => {
            let report = gate.trip("shutdown took too long");
            log(&format!(
                "still running {} s after {which}: exiting now (coils {})",
                EXIT_DEADLINE.as_secs(),
                if report.coils_zero {
                    "zero"
                } else {
                    "NOT confirmed zero"
                }
            ));
            exit_now(1);
        }
    }
}
