//! The control loop on its own named OS thread, owning the rig and all loop state; the rest of
//! the program talks to it only through a [`LoopHandle`] (an actor: a thread plus a handle).
//!
//! | direction | channel | why |
//! | --- | --- | --- |
//! | handlers -> loop | bounded `mpsc` of [`Command`], drained before each tick | backpressure; applied between ticks |
//! | loop -> handler | a `oneshot` reply inside each command | REST returns the real result or error |
//! | loop -> clients, latest state | `watch` of `Arc<Telemetry>` | slow clients skip stale state |
//! | loop -> clients, events | `broadcast` of [`Event`] | faults, mode changes; lagging clients skip |
//! | frames | JPEG encoded once on an encoder thread, `watch` of the newest | never per client, never on the loop |
//!
//! This is the loop shell: it owns the clock (pacing comes from the camera, stage timings from a
//! [`WallTickClock`]), decides overruns from the measured processing time, keeps a failing
//! camera from spinning the loop, and publishes telemetry and events. [`LoopCore::tick`] itself
//! reads no clock.
//!
//! A panic of the loop thread is caught: it trips the safety gate (coils zero), is published
//! as a `loop_crashed` event and through [`LoopHandle::crashed`] (`/status` answers 503), and
//! `serve` exits non-zero.
//!
//! The coils are zeroed when the thread ends for any reason ([`super::safety::LimitedCoils`] is
//! dropped with the loop state, and `shutdown` zeroes them first).

use std::sync::{Arc, Condvar, Mutex, OnceLock};
use std::thread::JoinHandle;
use std::time::Instant;

use tokio::sync::{broadcast, mpsc, oneshot, watch};

use super::commands::{Command, CommandError, Reply};
use super::loop_core::{LoopCore, LoopError, Rig};
use super::safety::FaultKind;
use super::safety_gate::SafetyGate;
use super::telemetry::{Event, Telemetry};
use super::timing::{TickClock, WallTickClock};
use crate::config::calibration_file;
use crate::config::{Config, LoopConfig};
use crate::frame::Frame;
use crate::rig::camera_deadline::DeadlineCamera;
use crate::rig::image_file::encode_jpeg;

/// One streamed frame: encoded once, shared by every client.
#[derive(Clone, Debug)]
pub struct EncodedFrame {
    pub seq: u64,
    /// Wall-clock time the frame reached the loop, Unix epoch [ns] (the WebSocket frame header's
    /// timestamp, so a page can show end-to-end latency).
    pub timestamp_ns: u64,
    pub width: u32,
    pub height: u32,
    pub jpeg: bytes::Bytes,
    /// The frame itself, for the API's streams at other sizes and qualities.
    pub frame: Arc<Frame>,
}

/// Takes every tick's telemetry and frame without blocking the loop: the run recorder
/// (`crate::recording`) queues them for its own thread, or drops and counts them.
pub trait TickSink: Send + Sync {
    fn tick(&self, telemetry: &Arc<Telemetry>, frame: Option<&Arc<Frame>>);
}

/// The sink, attached once after the loop started.
type SinkSlot = Arc<OnceLock<Arc<dyn TickSink>>>;

/// A frame and the wall-clock time it reached the loop [ns].
type CapturedFrame = (Arc<Frame>, u64);

/// Newest-wins hand-off of frames from the loop to the encoder.
struct LatestFrame {
    /// (the newest frame not yet encoded, closed)
    slot: Mutex<(Option<CapturedFrame>, bool)>,
    ready: Condvar,
}

impl LatestFrame {
    fn put(&self, frame: CapturedFrame) {
        let mut slot = self.slot.lock().unwrap_or_else(|e| e.into_inner());
        slot.0 = Some(frame);
        self.ready.notify_one();
    }

    fn close(&self) {
        self.slot.lock().unwrap_or_else(|e| e.into_inner()).1 = true;
        self.ready.notify_one();
    }

    /// The newest frame, or `None` once closed.
    fn take(&self) -> Option<CapturedFrame> {
        let mut slot = self.slot.lock().unwrap_or_else(|e| e.into_inner());
        loop {
            if let Some(f) = slot.0.take() {
                return Some(f);
            }
            if slot.1 {
                return None;
            }
            slot = self.ready.wait(slot).unwrap_or_else(|e| e.into_inner());
        }
    }
}

/// The way in to the loop. Cheap to clone.
#[derive(Clone)]
pub struct LoopHandle {
    commands: mpsc::Sender<Command>,
    /// Stops and holds ([`Command::is_safety`]): the loop takes these first.
    urgent: mpsc::Sender<Command>,
    /// How long a request waits for the loop (`server.command_timeout_s`).
    timeout: std::time::Duration,
    telemetry: watch::Receiver<Arc<Telemetry>>,
    frames: watch::Receiver<Option<Arc<EncodedFrame>>>,
    events: broadcast::Sender<Event>,
    threads: Arc<Mutex<Vec<JoinHandle<()>>>>,
    gate: SafetyGate,
    /// Why the loop thread crashed, once it has.
    crash: watch::Receiver<Option<String>>,
    sink: SinkSlot,
}

impl LoopHandle {
    fn queue(&self, command: &Command) -> &mpsc::Sender<Command> {
        if command.is_safety() {
            &self.urgent
        } else {
            &self.commands
        }
    }

    /// Send a command built around a reply channel and wait for its answer, at most
    /// `server.command_timeout_s` in all: past that it is refused as unavailable (503), and the
    /// loop drops it unanswered rather than act on it late (stops and holds it still carries out).
    pub async fn request<T>(
        &self,
        make: impl FnOnce(Reply<T>) -> Command,
    ) -> Result<T, CommandError> {
        let (tx, rx) = oneshot::channel();
        let command = make(tx);
        let safety = command.is_safety();
        let queue = self.queue(&command).clone();
        let answer = tokio::time::timeout(self.timeout, async move {
            queue
                .send(command)
                .await
                .map_err(|_| CommandError::Stopped)?;
            rx.await.map_err(|_| CommandError::Stopped)?
        });
        answer.await.unwrap_or_else(|_| {
            let what = if safety {
                "a stop is still carried out once it runs again"
            } else {
                "the command was dropped, not carried out"
            };
            Err(CommandError::Unavailable {
                message: format!(
                    "the control loop did not answer within {:.1} s (server.command_timeout_s): {what}",
                    self.timeout.as_secs_f64()
                ),
            })
        })
    }

    /// Send a command without waiting for an answer (fire and forget).
    /// Send a command that needs no answer, waiting for room in its queue (never dropped
    /// while the loop runs).
    pub async fn send(&self, command: Command) -> Result<(), CommandError> {
        self.queue(&command)
            .send(command)
            .await
            .map_err(|_| CommandError::Stopped)
    }

    pub fn notify(&self, command: Command) -> Result<(), CommandError> {
        self.queue(&command)
            .try_send(command)
            .map_err(|_| CommandError::Stopped)
    }

    pub fn telemetry(&self) -> Arc<Telemetry> {
        self.telemetry.borrow().clone()
    }

    /// Wait (up to `timeout`) until the published telemetry satisfies `ready`: after a command
    /// answered with a revision, a read then sees that revision (read-your-writes).
    pub async fn telemetry_where(
        &self,
        timeout: std::time::Duration,
        ready: impl Fn(&Telemetry) -> bool,
    ) -> Arc<Telemetry> {
        let mut rx = self.telemetry.clone();
        let found = tokio::time::timeout(timeout, async {
            rx.wait_for(|t| ready(t)).await.map(|t| t.clone())
        })
        .await;
        match found {
            Ok(Ok(t)) => t,
            _ => self.telemetry(),
        }
    }

    pub fn subscribe_telemetry(&self) -> watch::Receiver<Arc<Telemetry>> {
        self.telemetry.clone()
    }

    pub fn subscribe_frames(&self) -> watch::Receiver<Option<Arc<EncodedFrame>>> {
        self.frames.clone()
    }

    pub fn latest_frame(&self) -> Option<Arc<EncodedFrame>> {
        self.frames.borrow().clone()
    }

    pub fn subscribe_events(&self) -> broadcast::Receiver<Event> {
        self.events.subscribe()
    }

    /// Tell every client of an event raised outside the loop (an e-stop that failed to zero).
    pub fn publish_event(&self, event: Event) {
        let _ = self.events.send(event);
    }

    /// Hand every tick to `sink` from now on (once; false when one is attached already).
    pub fn attach_sink(&self, sink: Arc<dyn TickSink>) -> bool {
        self.sink.set(sink).is_ok()
    }

    /// The safety gate in front of the coils: tripping it zeroes them from the calling thread.
    pub fn gate(&self) -> &SafetyGate {
        &self.gate
    }

    /// Ask the loop to stop, zero the coils and wait for its threads.
    pub async fn shutdown(&self) {
        let _ = self.urgent.send(Command::Shutdown).await;
        let threads: Vec<JoinHandle<()>> =
            std::mem::take(&mut *self.threads.lock().unwrap_or_else(|e| e.into_inner()));
        let _ = tokio::task::spawn_blocking(move || {
            for t in threads {
                let _ = t.join();
            }
        })
        .await;
    }

    /// Why the loop thread crashed (a panic), once it has: the coils were zeroed by the gate.
    pub fn crashed(&self) -> Option<String> {
        self.crash.borrow().clone()
    }

    /// Wait until the loop thread crashes; the reason.
    pub async fn wait_crashed(&self) -> String {
        let mut rx = self.crash.clone();
        let found = rx.wait_for(|c| c.is_some()).await.map(|c| c.clone());
        match found {
            Ok(c) => c.unwrap_or_default(),
            // The loop ended without crashing and dropped the sender: never resolve.
            Err(_) => std::future::pending().await,
        }
    }

    /// True while the loop thread runs.
    pub fn is_running(&self) -> bool {
        !self.commands.is_closed()
    }
}

/// Put the calling thread in the SCHED_FIFO class at `priority` (Linux), so that other work on
/// a busy machine does not delay the loop's ticks.
#[cfg(target_os = "linux")]
pub fn set_realtime_priority(priority: u32) -> std::io::Result<()> {
    let param = libc::sched_param {
        sched_priority: priority.min(99) as libc::c_int,
    };
    // SAFETY: pthread_self() is the calling thread, and `param` is a valid, initialised
    // sched_param that lives for the duration of the call.
    let rc = unsafe { libc::pthread_setschedparam(libc::pthread_self(), libc::SCHED_FIFO, &param) };
    if rc == 0 {
        Ok(())
    } else {
        Err(std::io::Error::from_raw_os_error(rc))
    }
}

/// The camera thread's nice value (-20 highest, 0 normal).
const CAMERA_NICE: i32 = -5;

/// Give the calling thread the nice value `nice` (Linux threads have their own).
#[cfg(target_os = "linux")]
fn raise_thread_priority(nice: i32) -> std::io::Result<()> {
    // SAFETY: gettid has no preconditions; setpriority only reads its integer arguments.
    let rc = unsafe {
        let tid = libc::gettid();
        libc::setpriority(libc::PRIO_PROCESS, tid as libc::id_t, nice)
    };
    if rc == 0 {
        Ok(())
    } else {
        Err(std::io::Error::last_os_error())
    }
}

#[cfg(not(target_os = "linux"))]
fn raise_thread_priority(_nice: i32) -> std::io::Result<()> {
    Err(std::io::Error::other(
        "thread priorities are only set on Linux",
    ))
}

#[cfg(not(target_os = "linux"))]
pub fn set_realtime_priority(_priority: u32) -> std::io::Result<()> {
    Err(std::io::Error::other(
        "real-time scheduling is only set up on Linux",
    ))
}

/// Counts ticks whose processing overran the period; `loop.overrun_limit` in a row is a fault.
struct OverrunWatch {
    factor: f64,
    limit: u32,
    nominal_s: f64,
    in_a_row: u32,
}

impl OverrunWatch {
    fn new(c: &LoopConfig) -> Self {
        OverrunWatch {
            factor: c.overrun_factor,
            limit: c.overrun_limit,
            nominal_s: 1.0 / c.rate_hz,
            in_a_row: 0,
        }
    }

    /// The fault's message once `processing_s` completes a run of overruns.
    fn check(&mut self, processing_s: f64) -> Option<String> {
        if processing_s <= self.factor * self.nominal_s {
            self.in_a_row = 0;
            return None;
        }
        self.in_a_row += 1;
        if self.in_a_row < self.limit {
            return None;
        }
        let message = format!(
            "processing took {:.1} ms, more than {} x the {:.1} ms period, {} ticks in a row",
            processing_s * 1e3,
            self.factor,
            self.nominal_s * 1e3,
            self.in_a_row
        );
        self.in_a_row = 0;
        Some(message)
    }
}

/// Build the loop state and start the loop and encoder threads. The camera's pixel-to-rig
/// transform comes from the calibration file when there is one (read here, before the loop
/// starts), else the nominal one; the delay and exposure from the timing file beside it when a
/// timing identification saved one at this loop rate.
pub fn spawn(config: Config, rig: Rig) -> Result<LoopHandle, LoopError> {
    let (transform, source) = calibration_file::load_transform(&config)?;
    let stream_period_s = 1.0 / config.control_loop.stream_fps;
    let loop_period_s = 1.0 / config.control_loop.rate_hz;
    let quality = config.control_loop.jpeg_quality;
    let mut overruns = OverrunWatch::new(&config.control_loop);
    let timeout = std::time::Duration::from_secs_f64(config.server.command_timeout_s);
    // The real-time loop never blocks on the camera past its deadline (headless runs of the
    // loop core, which own their pace, read the camera directly).
    let mut rig = rig;
    let deadline = std::time::Duration::from_secs_f64(loop_period_s)
        + std::time::Duration::from_millis(config.control_loop.frame_deadline_ms);
    // The camera thread is on the control path (the twin's camera steps the world and renders
    // there), so a busy machine must not starve it past its deadline; it is raised within
    // normal scheduling rather than made real-time, which a twin running flat out on a virtual
    // clock would turn into two real-time threads holding the cores.
    let raise_camera = config.control_loop.realtime_priority > 0;
    rig.camera = Box::new(
        DeadlineCamera::new(rig.camera, deadline, move || {
            if raise_camera {
                if let Err(e) = raise_thread_priority(CAMERA_NICE) {
                    tracing::debug!(error = %e, "camera thread at normal priority");
                }
            }
        })
        .map_err(|e| LoopError::Thread(format!("the camera thread: {e}")))?,
    );
    let saved_timing = crate::config::timing_file::load_for_start(&config)?;
    let mut core = LoopCore::with_transform(config, rig, transform, source)?;
    if let Some(t) = saved_timing {
        // The timing identified before (`timing.toml` beside the calibration); an exposure it
        // could not tell stays the one configured now.
        let exposure = if t.exposure_identified {
            t.exposure_s
        } else {
            core.config().estimator.exposure_s
        };
        core.apply_timing(t.actuation_delay_s, exposure);
    }
    let gate = core.gate();
    let (command_tx, mut command_rx) = mpsc::channel::<Command>(64);
    let (urgent_tx, mut urgent_rx) = mpsc::channel::<Command>(16);
    let (telemetry_tx, telemetry_rx) = watch::channel(Arc::new(core.telemetry()));
    let (frame_tx, frame_rx) = watch::channel::<Option<Arc<EncodedFrame>>>(None);
    let (event_tx, _) = broadcast::channel::<Event>(256);
    let latest = Arc::new(LatestFrame {
        slot: Mutex::new((None, false)),
        ready: Condvar::new(),
    });

    let encoder_latest = latest.clone();
    let encoder = std::thread::Builder::new()
        .name("frame-encoder".into())
        .spawn(move || {
            while let Some((frame, captured_ns)) = encoder_latest.take() {
                match encode_jpeg(&frame, quality) {
                    Ok(jpeg) => {
                        let _ = frame_tx.send(Some(Arc::new(EncodedFrame {
                            seq: frame.seq,
                            timestamp_ns: captured_ns,
                            width: frame.width,
                            height: frame.height,
                            jpeg: bytes::Bytes::from(jpeg),
                            frame: frame.clone(),
                        })));
                    }
                    Err(e) => tracing::warn!(error = %e, "frame not encoded"),
                }
            }
        })
        .expect("spawn the frame encoder thread");

    let realtime_priority = core.config().control_loop.realtime_priority;
    let (crash_tx, crash_rx) = watch::channel::<Option<String>>(None);
    let crash_gate = gate.clone();
    let loop_events = event_tx.clone();
    let loop_latest = latest.clone();
    let sink: SinkSlot = Arc::new(OnceLock::new());
    let loop_sink = sink.clone();
    let control = std::thread::Builder::new()
        .name("control-loop".into())
        .spawn(move || {
            if realtime_priority > 0 {
                match set_realtime_priority(realtime_priority) {
                    Ok(()) => tracing::info!(priority = realtime_priority, "control loop runs at real-time priority"),
                    Err(e) => tracing::warn!(error = %e, "control loop runs at normal priority (no real-time scheduling)"),
                }
            }
            // A panic anywhere in the loop must not leave the coils on, nor the server
            // answering with stale data: caught here, it trips the gate and is published.
            let run = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                let clock = WallTickClock::new();
                let mut last_streamed: Option<Instant> = None;
                'run: loop {
                    let mut handled = false;
                    loop {
                        // Stops and holds first, before every queued edit.
                        let next = match urgent_rx.try_recv() {
                            Ok(command) => Ok(command),
                            Err(_) => command_rx.try_recv(),
                        };
                        match next {
                            Ok(Command::Shutdown) => break 'run,
                            Ok(command) if command.abandoned() && !command.is_safety() => {
                                tracing::warn!("a command whose client gave up waiting was dropped");
                            }
                            Ok(command) => {
                                core.handle(command, &clock);
                                handled = true;
                            }
                            Err(mpsc::error::TryRecvError::Empty) => break,
                            Err(mpsc::error::TryRecvError::Disconnected) => break 'run,
                        }
                    }
                    if handled {
                        // Readers see a change at once, not a tick later.
                        telemetry_tx.send_replace(Arc::new(core.telemetry()));
                    }
                    let started_s = clock.monotonic_s();
                    let mut outcome = core.tick_timed(&clock);
                    if outcome.frame.is_none() {
                        if clock.monotonic_s() - started_s < 0.5 * loop_period_s {
                            // A camera that fails at once must not spin the loop.
                            std::thread::sleep(std::time::Duration::from_secs_f64(loop_period_s));
                        }
                    } else if let Some(message) =
                        overruns.check(clock.monotonic_s() - outcome.arrived_s)
                    {
                        core.latch(FaultKind::LoopOverrun, message);
                        outcome.events.extend(core.take_events());
                        outcome.telemetry = core.telemetry();
                    }
                    let captured_ns = (outcome.telemetry.frame.captured_unix_ms * 1e6) as u64;
                    for event in outcome.events {
                        let _ = loop_events.send(event);
                    }
                    let telemetry = Arc::new(outcome.telemetry);
                    if let Some(sink) = loop_sink.get() {
                        sink.tick(&telemetry, outcome.frame.as_ref());
                    }
                    telemetry_tx.send_replace(telemetry);
                    if let Some(frame) = outcome.frame {
                        let since = last_streamed.map(|t: Instant| t.elapsed().as_secs_f64());
                        if stream_due(since, stream_period_s, loop_period_s) {
                            last_streamed = Some(Instant::now());
                            loop_latest.put((frame, captured_ns));
                        }
                    }
                }
            }));
            match run {
                Ok(()) => core.shutdown(),
                Err(panic) => {
                    let message = panic
                        .downcast_ref::<&str>()
                        .map(|s| s.to_string())
                        .or_else(|| panic.downcast_ref::<String>().cloned())
                        .unwrap_or_else(|| "a panic without a message".into());
                    let reason = format!("the control loop crashed: {message}");
                    let report = crash_gate.trip(&reason);
                    tracing::error!(%reason, coils_zero = report.coils_zero, "control loop crashed");
                    let _ = crash_tx.send(Some(reason.clone()));
                    let _ = loop_events.send(Event::LoopCrashed {
                        message: reason,
                        coils_zero: report.coils_zero,
                    });
                }
            }
            loop_latest.close();
            tracing::info!("control loop stopped; coils zeroed");
        })
        .expect("spawn the control loop thread");

    Ok(LoopHandle {
        commands: command_tx,
        urgent: urgent_tx,
        timeout,
        telemetry: telemetry_rx,
        frames: frame_rx,
        events: event_tx,
        threads: Arc::new(Mutex::new(vec![control, encoder])),
        gate,
        crash: crash_rx,
        sink,
    })
}

/// Is a frame due for streaming, `since_s` after the last one streamed (`None`: none yet)?
/// Ticks jitter around the loop period, so a frame counts as due half a loop period early:
/// with `stream_fps` equal to the loop rate every frame goes out, not only those that happen
/// to arrive a little late.
fn stream_due(since_s: Option<f64>, stream_period_s: f64, loop_period_s: f64) -> bool {
    since_s.is_none_or(|s| s >= stream_period_s - 0.5 * loop_period_s)
}

#[cfg(test)]
mod tests {
    use super::stream_due;

    #[test]
    fn frames_stream_at_the_configured_rate_despite_jitter() {
        let loop_period = 1.0 / 30.0;
        // Streaming at the loop rate: an early tick (32.9 ms after a 33.3 ms period) still
        // streams; a tick right after a streamed one does not.
        assert!(stream_due(None, loop_period, loop_period));
        assert!(stream_due(Some(0.0329), loop_period, loop_period));
        assert!(!stream_due(Some(0.010), loop_period, loop_period));
        // At half the loop rate: every other tick, early or late.
        let half = 2.0 * loop_period;
        assert!(!stream_due(Some(0.0335), half, loop_period));
        assert!(stream_due(Some(0.0660), half, loop_period));
        // Count over jittered ticks: 1 s of ticks alternating 32.8 / 33.8 ms.
        for (stream, expected) in [(loop_period, 30), (half, 15)] {
            let (mut since, mut sent) = (None::<f64>, 0);
            for k in 0..30 {
                if stream_due(since, stream, loop_period) {
                    sent += 1;
                    since = Some(0.0);
                }
                let dt = if k % 2 == 0 { 0.0328 } else { 0.0338 };
                since = since.map(|s| s + dt);
            }
            assert_eq!(sent, expected, "stream period {stream}");
        }
    }
}
