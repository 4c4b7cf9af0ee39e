//! The recorder: one run at a time written to `runs/<id>.mcap` on its own thread, fed by the
//! loop through a bounded queue it never waits on (a full queue drops the tick and counts it),
//! and listed in the catalog. A full disk (the per-run or total limit, or a failing write) stops
//! the recording with a `run_stopped` event, never the loop or the coils.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{sync_channel, Receiver, RecvTimeoutError, SyncSender, TrySendError};
use std::sync::{Arc, Mutex, MutexGuard, OnceLock};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use serde_json::{json, Value};

use super::catalog::{Catalog, CatalogError, NewRun, RunEnd, RunFilter, RunInfo};
use super::mcap_file::{self, McapFileError, RunFile};
use super::metrics::RunMetrics;
use super::replay::{CsvExport, SnapshotExport, TimelineExport};
use super::run_index::{self, RunReader};
use super::tick_record::{self, TickRecord};
use super::RecordingConfig;
use crate::frame::Frame;
use crate::runtime::{Event, LoopHandle, Telemetry, TickSink};

pub const SOFTWARE_VERSION: &str = concat!("microsteer ", env!("CARGO_PKG_VERSION"));

#[derive(Debug, thiserror::Error)]
pub enum RecordingError {
    #[error(transparent)]
    Catalog(#[from] CatalogError),
    #[error(transparent)]
    File(#[from] McapFileError),
    #[error("data directory {path}: {source}")]
    DataDir {
        path: String,
        source: std::io::Error,
    },
    #[error("run {id} is recording; stop it first")]
    Busy { id: i64 },
    #[error("no run {id}")]
    NoSuchRun { id: i64 },
    #[error("no run is recording")]
    NotRecording,
    #[error("the recordings take {used_mb:.1} MB, the limit is recording.max_total_mb = {limit_mb} MB: delete runs first")]
    DiskFull { used_mb: f64, limit_mb: f64 },
    #[error("run {id} has no frame {n} (it recorded {frames})")]
    NoSuchFrame { id: i64, n: u64, frames: u64 },
    #[error("all {limit} replay readers are busy (recording.replay_reads): try again shortly")]
    ReplayBusy { limit: usize },
    #[error("run {id} is recording and its file cannot be read as it is now ({reason}): try again, or stop the run first")]
    SnapshotUnavailable { id: i64, reason: String },
}

/// What `POST /runs` asks for.
#[derive(Clone, Debug, Default)]
pub struct StartRun {
    pub name: String,
    pub notes: String,
    pub tags: Vec<String>,
    /// Every Nth camera frame is recorded; 0 records none.
    pub frame_decimation: u32,
    /// The configuration to keep with the run, when it is not the recorder's own (each of
    /// `reproduce --record`'s runs has its own setup).
    pub config: Option<Value>,
}

enum Item {
    Tick(Arc<Telemetry>, Option<Arc<Frame>>),
    /// An event or a command, with the wall time it happened [ns since the Unix epoch].
    Event(Event, u64),
    Command(Value, u64),
    /// Stop the run once everything queued before this is written, and answer on `done`.
    Stop {
        reason: String,
        done: std::sync::mpsc::Sender<Result<RunInfo, RecordingError>>,
    },
}

/// How long a stop waits for the queue ahead of it to be written before it stops the run
/// where the writer is (a stalled disk must not hang the API).
const STOP_DRAIN: Duration = Duration::from_secs(10);

/// Room for events and commands waiting to be written. They have their own queue: they are
/// few, and none may be lost because the writer lags behind the ticks and frames.
const NOTES_QUEUE: usize = 4096;

/// The run being written.
struct ActiveRun {
    id: i64,
    file: RunFile,
    frame_every: u32,
    frames_seen: u64,
    frames: u64,
    ticks: u64,
    /// Ticks written out in whole chunks (readable after a crash).
    flushed_ticks: u64,
    last_flush: Instant,
    last_scene: Option<Value>,
    metrics: RunMetrics,
    /// The other runs' size when this one started [bytes].
    others_bytes: u64,
}

struct Shared {
    dir: PathBuf,
    config: RecordingConfig,
    jpeg_quality: u32,
    config_json: Value,
    catalog: Mutex<Catalog>,
    slot: Mutex<Option<ActiveRun>>,
    active: AtomicBool,
    dropped: AtomicU64,
    loop_handle: OnceLock<LoopHandle>,
    /// Replay reads at once (frames, samples, timelines, live downloads): each holds one chunk
    /// of a recording in memory while it works.
    replay: Arc<tokio::sync::Semaphore>,
    /// What the start's scrub rewrote: catalog rows, run files.
    scrubbed: (usize, usize),
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

fn unix_now_s() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

fn unix_now_ns() -> u64 {
    (unix_now_s() * 1e9) as u64
}

/// The loop's side: hands ticks to the queue, never waits.
struct Tap {
    shared: Arc<Shared>,
    tx: SyncSender<Item>,
}

impl TickSink for Tap {
    fn tick(&self, telemetry: &Arc<Telemetry>, frame: Option<&Arc<Frame>>) {
        if !self.shared.active.load(Ordering::Relaxed) {
            return;
        }
        match self
            .tx
            .try_send(Item::Tick(telemetry.clone(), frame.cloned()))
        {
            Ok(()) => {}
            Err(TrySendError::Full(_)) | Err(TrySendError::Disconnected(_)) => {
                self.shared.dropped.fetch_add(1, Ordering::Relaxed);
            }
        }
    }
}

pub struct Recorder {
    shared: Arc<Shared>,
    tx: SyncSender<Item>,
    /// Events and commands (written before the next tick the writer takes).
    notes_tx: SyncSender<Item>,
    /// The writer thread; it ends when the last sender (the loop's sink too) is gone.
    _thread: JoinHandle<()>,
}

impl Recorder {
    /// Open the data directory `dir` (created if missing): the catalog, and every run a crash
    /// left `recording` marked `interrupted` and its file rewritten whole. Starts the writer
    /// thread. `config` is the snapshot each run records.
    pub fn open(
        dir: &Path,
        config: &crate::config::Config,
    ) -> Result<Arc<Recorder>, RecordingError> {
        let runs = dir.join("runs");
        std::fs::create_dir_all(&runs).map_err(|source| RecordingError::DataDir {
            path: runs.display().to_string(),
            source,
        })?;
        let catalog = Catalog::open(&dir.join("runs.sqlite"))?;
        let scrubbed_rows = catalog.scrub_secrets()?;
        for run in catalog.recording()? {
            let path = runs.join(format!("{}.mcap", run.id));
            let found = close_cut_file(&path);
            tracing::warn!(
                run = run.id,
                ticks = found.ticks,
                "run cut off by a crash: marked interrupted"
            );
            catalog.finish(
                run.id,
                &RunEnd {
                    ended_unix_s: if found.last_log_time_ns > 0 {
                        found.last_log_time_ns as f64 * 1e-9
                    } else {
                        run.started_unix_s
                    },
                    status: "interrupted",
                    reason: "crash",
                    metrics: &json!({}),
                    size_bytes: found.size_bytes,
                    ticks: found.ticks,
                    frames: found.frames,
                    dropped: 0,
                },
            )?;
        }
        let scrubbed_files = scrub_run_files(&runs, &catalog);
        if scrubbed_rows + scrubbed_files > 0 {
            tracing::warn!(
                catalog_rows = scrubbed_rows,
                mcap_files = scrubbed_files,
                "recordings of an earlier version held the operator token in clear: rewritten \
                 without it (change any token used with that version)"
            );
        } else {
            tracing::info!(
                catalog_rows = 0,
                mcap_files = 0,
                "recordings checked: no secret in clear"
            );
        }
        let shared = Arc::new(Shared {
            dir: dir.to_path_buf(),
            config: config.recording.clone(),
            jpeg_quality: config.control_loop.jpeg_quality,
            config_json: serde_json::to_value(config).unwrap_or(Value::Null),
            catalog: Mutex::new(catalog),
            slot: Mutex::new(None),
            active: AtomicBool::new(false),
            dropped: AtomicU64::new(0),
            loop_handle: OnceLock::new(),
            replay: Arc::new(tokio::sync::Semaphore::new(config.recording.replay_reads)),
            scrubbed: (scrubbed_rows, scrubbed_files),
        });
        let (tx, rx) = sync_channel(config.recording.queue_ticks);
        let (notes_tx, notes_rx) = sync_channel(NOTES_QUEUE);
        let writer_shared = shared.clone();
        let thread = std::thread::Builder::new()
            .name("run-recorder".into())
            .spawn(move || writer_thread(writer_shared, rx, notes_rx))
            .map_err(|source| RecordingError::DataDir {
                path: "<recorder thread>".into(),
                source,
            })?;
        Ok(Arc::new(Recorder {
            shared,
            tx,
            notes_tx,
            _thread: thread,
        }))
    }

    pub fn data_dir(&self) -> &Path {
        &self.shared.dir
    }

    /// How many catalog rows and run files the scrub at open rewrote (secrets an earlier
    /// version wrote in clear).
    pub fn scrubbed(&self) -> (usize, usize) {
        self.shared.scrubbed
    }

    /// Record what `loop_handle` does: its ticks (through the loop's sink) and its events.
    /// Call once, on a tokio runtime.
    pub fn attach(&self, loop_handle: &LoopHandle) {
        let _ = self.shared.loop_handle.set(loop_handle.clone());
        loop_handle.attach_sink(Arc::new(Tap {
            shared: self.shared.clone(),
            tx: self.tx.clone(),
        }));
        let mut events = loop_handle.subscribe_events();
        let shared = self.shared.clone();
        let tx = self.notes_tx.clone();
        tokio::spawn(async move {
            use tokio::sync::broadcast::error::RecvError;
            loop {
                match events.recv().await {
                    Ok(e) => {
                        if shared.active.load(Ordering::Relaxed)
                            && tx.try_send(Item::Event(e, unix_now_ns())).is_err()
                        {
                            shared.dropped.fetch_add(1, Ordering::Relaxed);
                        }
                    }
                    Err(RecvError::Lagged(_)) => continue,
                    Err(RecvError::Closed) => break,
                }
            }
        });
    }

    /// Record one tick for a caller that can wait (the experiment suite runs faster than real
    /// time): waits while the queue is full instead of dropping, so the run holds every tick.
    /// Never called from the control loop, which goes through its non-blocking sink.
    pub fn record_tick(&self, telemetry: Arc<Telemetry>, frame: Option<Arc<Frame>>) {
        if self.shared.active.load(Ordering::Relaxed) {
            let _ = self.tx.send(Item::Tick(telemetry, frame));
        }
    }

    /// Record a command, who sent it and its answer (while a run records). A value under a
    /// secret's key is redacted first, wherever it is in the record.
    pub fn command(&self, mut record: Value) {
        super::scrub::redact(&mut record);
        if self.shared.active.load(Ordering::Relaxed)
            && self
                .notes_tx
                .try_send(Item::Command(record, unix_now_ns()))
                .is_err()
        {
            self.shared.dropped.fetch_add(1, Ordering::Relaxed);
        }
    }

    /// The run recording now, if any.
    pub fn active_id(&self) -> Option<i64> {
        lock(&self.shared.slot).as_ref().map(|r| r.id)
    }

    /// Start a run (blocking: creates the file).
    pub fn start(&self, req: StartRun, operator: &str) -> Result<RunInfo, RecordingError> {
        let mut slot = lock(&self.shared.slot);
        if let Some(r) = slot.as_ref() {
            return Err(RecordingError::Busy { id: r.id });
        }
        let catalog = lock(&self.shared.catalog);
        let others_bytes = catalog.total_bytes()?;
        let limit_mb = self.shared.config.max_total_mb;
        if others_bytes as f64 >= limit_mb * 1e6 {
            return Err(RecordingError::DiskFull {
                used_mb: others_bytes as f64 / 1e6,
                limit_mb,
            });
        }
        let name = if req.name.trim().is_empty() {
            "run".to_string()
        } else {
            req.name.chars().take(200).collect()
        };
        let started = unix_now_s();
        let id = catalog.insert(&NewRun {
            name: &name,
            operator,
            started_unix_s: started,
            config: req.config.as_ref().unwrap_or(&self.shared.config_json),
            software_version: SOFTWARE_VERSION,
            notes: &req.notes,
            tags: &req.tags,
            frame_every: req.frame_decimation,
        })?;
        let run = catalog.get(id)?.ok_or(RecordingError::NoSuchRun { id })?;
        let mut metadata = metadata_of(&run);
        // What the run starts uncalibrated (its metrics say what any tick was).
        if let Some(h) = self.shared.loop_handle.get() {
            let status = h.telemetry().calibration_status.clone();
            metadata.insert("uncalibrated".into(), status.uncalibrated.join(","));
            metadata.insert("calibration_camera".into(), status.camera.into());
            metadata.insert("calibration_timing".into(), status.timing.into());
            metadata.insert("calibration_field".into(), status.field.into());
        }
        let file = match RunFile::create(&self.path(id), metadata) {
            Ok(f) => f,
            Err(e) => {
                let _ = catalog.delete(id);
                return Err(e.into());
            }
        };
        *slot = Some(ActiveRun {
            id,
            file,
            frame_every: req.frame_decimation,
            frames_seen: 0,
            frames: 0,
            ticks: 0,
            flushed_ticks: 0,
            last_flush: Instant::now(),
            last_scene: None,
            metrics: RunMetrics::default(),
            others_bytes,
        });
        self.shared.dropped.store(0, Ordering::Relaxed);
        self.shared.active.store(true, Ordering::Relaxed);
        drop(catalog);
        drop(slot);
        tracing::info!(run = id, %name, operator, "run recording");
        self.shared.publish(Event::RunStarted { run_id: id, name });
        Ok(run)
    }

    /// Stop the run `id` (or the one recording, when `None`); a run that already stopped
    /// answers as it is.
    pub fn stop(&self, id: Option<i64>, reason: &str) -> Result<RunInfo, RecordingError> {
        match (id, self.active_id()) {
            (None, None) => Err(RecordingError::NotRecording),
            (Some(id), current) if current != Some(id) => self.get(id),
            _ => self.stop_after_queue(reason),
        }
    }

    /// Stop the active run after the ticks, events and commands queued before the request
    /// are written: a run holds everything up to the moment it was stopped, however far the
    /// writer lags behind the loop. Falls back to stopping at once after [`STOP_DRAIN`].
    fn stop_after_queue(&self, reason: &str) -> Result<RunInfo, RecordingError> {
        let (done, answer) = std::sync::mpsc::channel();
        let mut item = Item::Stop {
            reason: reason.to_string(),
            done,
        };
        let deadline = Instant::now() + STOP_DRAIN;
        loop {
            match self.tx.try_send(item) {
                Ok(()) => break,
                Err(TrySendError::Full(back)) if Instant::now() < deadline => {
                    item = back;
                    std::thread::sleep(Duration::from_millis(1));
                }
                Err(_) => return self.shared.stop(reason),
            }
        }
        match answer.recv_timeout(deadline.saturating_duration_since(Instant::now())) {
            Ok(result) => result,
            Err(_) => self.shared.stop(reason),
        }
    }

    /// Stop any run (the server is stopping) and the writer thread.
    pub fn shutdown(&self) {
        if self.active_id().is_some() {
            let _ = self.stop_after_queue("shutdown");
        }
    }

    pub fn path(&self, id: i64) -> PathBuf {
        self.shared.dir.join("runs").join(format!("{id}.mcap"))
    }

    pub fn list(&self, filter: &RunFilter) -> Result<Vec<RunInfo>, RecordingError> {
        let runs = lock(&self.shared.catalog).list(filter)?;
        Ok(runs.into_iter().map(|r| self.shared.live(r)).collect())
    }

    pub fn get(&self, id: i64) -> Result<RunInfo, RecordingError> {
        let run = lock(&self.shared.catalog)
            .get(id)?
            .ok_or(RecordingError::NoSuchRun { id })?;
        Ok(self.shared.live(run))
    }

    pub fn patch(
        &self,
        id: i64,
        notes: Option<&str>,
        tags: Option<&[String]>,
    ) -> Result<RunInfo, RecordingError> {
        if !lock(&self.shared.catalog).patch(id, notes, tags)? {
            return Err(RecordingError::NoSuchRun { id });
        }
        self.get(id)
    }

    /// Delete a run that is not recording: its catalog entry and its file.
    pub fn delete(&self, id: i64) -> Result<(), RecordingError> {
        if self.active_id() == Some(id) {
            return Err(RecordingError::Busy { id });
        }
        if !lock(&self.shared.catalog).delete(id)? {
            return Err(RecordingError::NoSuchRun { id });
        }
        let _ = std::fs::remove_file(self.path(id));
        Ok(())
    }

    /// The bound on concurrent replay reads: a permit for one now, or `ReplayBusy`.
    pub fn try_replay_permit(&self) -> Result<tokio::sync::OwnedSemaphorePermit, RecordingError> {
        self.shared
            .replay
            .clone()
            .try_acquire_owned()
            .map_err(|_| RecordingError::ReplayBusy {
                limit: self.shared.config.replay_reads,
            })
    }

    /// A permit for one replay read, waiting up to `wait` for one to be free (a page replaying
    /// a run asks for frames a few at a time); then `ReplayBusy`.
    pub async fn replay_permit(
        &self,
        wait: Duration,
    ) -> Result<tokio::sync::OwnedSemaphorePermit, RecordingError> {
        match tokio::time::timeout(wait, self.shared.replay.clone().acquire_owned()).await {
            Ok(Ok(permit)) => Ok(permit),
            _ => Err(RecordingError::ReplayBusy {
                limit: self.shared.config.replay_reads,
            }),
        }
    }

    /// The replay readers' semaphore, for a stream that takes a permit for each piece.
    pub fn replay_slots(&self) -> Arc<tokio::sync::Semaphore> {
        self.shared.replay.clone()
    }

    /// A reader of run `id`'s file through its index (blocking: reads the summary, or, for a
    /// run recording, scans what the writer has flushed so far).
    pub fn reader(&self, id: i64) -> Result<(RunInfo, RunReader), RecordingError> {
        let run = self.get(id)?;
        let flushed = lock(&self.shared.slot)
            .as_ref()
            .filter(|a| a.id == id)
            .map(|a| a.file.durable_bytes());
        match RunReader::open(&self.path(id), flushed) {
            Ok(reader) => Ok((run, reader)),
            Err(e) if flushed.is_some() => Err(RecordingError::SnapshotUnavailable {
                id,
                reason: e.to_string(),
            }),
            Err(e) => Err(e.into()),
        }
    }

    /// The run's ticks as CSV, piece by piece: a header naming every column with its unit, one
    /// row per tick.
    pub fn csv_export(&self, id: i64) -> Result<CsvExport, RecordingError> {
        let (_, reader) = self.reader(id)?;
        Ok(CsvExport::new(reader))
    }

    /// The whole CSV in memory (tests, small runs; the API streams [`Self::csv_export`]).
    pub fn samples_csv(&self, id: i64) -> Result<String, RecordingError> {
        let bytes = super::replay::collect(self.csv_export(id)?)?;
        Ok(String::from_utf8_lossy(&bytes).into_owned())
    }

    /// What the dashboard replays, piece by piece: every `every`th tick record (the last one
    /// always), every scene change with the tick it took effect at, and every recorded frame's
    /// number with the tick it was taken at.
    pub fn timeline_export(&self, id: i64, every: u64) -> Result<TimelineExport, RecordingError> {
        let (run, reader) = self.reader(id)?;
        let run = serde_json::to_value(run).unwrap_or(Value::Null);
        Ok(TimelineExport::new(reader, &run, every))
    }

    /// The run's `n`th recorded frame (from 0), a JPEG: the chunk that holds it is found by the
    /// chunks' message counts, and only it is read.
    pub fn frame(&self, id: i64, n: u64) -> Result<Vec<u8>, RecordingError> {
        let (_, reader) = self.reader(id)?;
        let Some(camera) = reader.index.channel_id(mcap_file::CAMERA) else {
            return Err(RecordingError::NoSuchFrame { id, n, frames: 0 });
        };
        match reader.nth(camera, n)? {
            Ok(data) => mcap_file::jpeg_of(&data).ok_or_else(|| {
                RecordingError::File(McapFileError::Index(format!(
                    "frame {n} of run {id} holds no JPEG"
                )))
            }),
            Err(frames) => Err(RecordingError::NoSuchFrame { id, n, frames }),
        }
    }

    /// The MCAP file of run `id` while it records: what the writer has flushed, with a summary
    /// and footer for it (the file on disk untouched). `None` when the run is not recording
    /// (its file is whole as it is).
    pub fn live_snapshot(&self, id: i64) -> Result<Option<SnapshotExport>, RecordingError> {
        if self.active_id() != Some(id) {
            return Ok(None);
        }
        let (_, reader) = self.reader(id)?;
        if !reader.live {
            // The run stopped between the two looks: its file is whole now.
            return Ok(None);
        }
        SnapshotExport::new(reader)
            .map(Some)
            .map_err(|e| RecordingError::SnapshotUnavailable {
                id,
                reason: e.to_string(),
            })
    }
}

/// What a cut-off file holds, once closed.
#[derive(Default)]
struct Found {
    ticks: u64,
    frames: u64,
    size_bytes: u64,
    last_log_time_ns: u64,
}

/// Close the file of a run a crash cut off ([`run_index::repair`]) and count what it holds.
fn close_cut_file(path: &Path) -> Found {
    let counted = |index: &run_index::RunIndex, size_bytes| {
        let count = |topic| index.channel_id(topic).map_or(0, |id| index.count(id));
        Found {
            ticks: count(mcap_file::TICK),
            frames: count(mcap_file::CAMERA),
            size_bytes,
            last_log_time_ns: index.last_log_time(),
        }
    };
    let size = || std::fs::metadata(path).map_or(0, |m| m.len());
    match run_index::repair(path) {
        Ok(Some((repaired, index))) => {
            tracing::info!(
                path = %path.display(),
                cut_bytes = repaired.cut_bytes,
                "cut-off recording closed with a summary"
            );
            counted(&index, repaired.size_bytes)
        }
        // Finished after all (the crash came after the summary was written).
        Ok(None) => match RunReader::open(path, None) {
            Ok(reader) => counted(&reader.index, size()),
            Err(_) => Found {
                size_bytes: size(),
                ..Found::default()
            },
        },
        Err(e) => {
            tracing::warn!(path = %path.display(), error = %e, "cut-off recording not repaired");
            Found {
                size_bytes: size(),
                ..Found::default()
            }
        }
    }
}

/// Rewrite every run file in `runs` whose metadata holds a secret in clear (an earlier version
/// wrote the configuration so), and delete what a rewrite cut short left; how many files were
/// rewritten. A file without its summary is repaired first. The catalog's sizes follow.
fn scrub_run_files(runs: &Path, catalog: &Catalog) -> usize {
    let Ok(entries) = std::fs::read_dir(runs) else {
        return 0;
    };
    let mut scrubbed = 0;
    for entry in entries.flatten() {
        let path = entry.path();
        let name = entry.file_name().to_string_lossy().into_owned();
        // A rewrite (or an earlier version's recovery) cut short: the original is whole.
        if name.ends_with(".mcap.rewriting") || name.ends_with(".mcap.recovering") {
            let _ = std::fs::remove_file(&path);
            continue;
        }
        let Some(id) = name
            .strip_suffix(".mcap")
            .and_then(|stem| stem.parse::<i64>().ok())
        else {
            continue;
        };
        let edit = |m: &mut mcap::records::Metadata| super::scrub::redact_metadata(&mut m.metadata);
        let mut result = run_index::rewrite_metadata(&path, edit);
        if matches!(result, Err(McapFileError::Unfinished)) {
            let _ = run_index::repair(&path);
            result = run_index::rewrite_metadata(&path, edit);
        }
        match result {
            Ok(true) => {
                scrubbed += 1;
                if let Ok(m) = std::fs::metadata(&path) {
                    let _ = catalog.set_size(id, m.len());
                }
            }
            Ok(false) => {}
            Err(e) => {
                tracing::error!(path = %path.display(), error = %e, "run file not checked for secrets")
            }
        }
    }
    scrubbed
}

impl Drop for Recorder {
    fn drop(&mut self) {
        self.shutdown();
    }
}

/// The catalog's view of a run as MCAP metadata.
fn metadata_of(run: &RunInfo) -> BTreeMap<String, String> {
    BTreeMap::from([
        ("id".into(), run.id.to_string()),
        ("name".into(), run.name.clone()),
        ("operator".into(), run.operator.clone()),
        ("started_unix_s".into(), run.started_unix_s.to_string()),
        ("software_version".into(), run.software_version.clone()),
        ("notes".into(), run.notes.clone()),
        ("frame_every".into(), run.frame_every.to_string()),
        ("config".into(), run.config.to_string()),
    ])
}

impl Shared {
    fn publish(&self, event: Event) {
        if let Some(h) = self.loop_handle.get() {
            h.publish_event(event);
        }
    }

    /// A run recording now shows its counts so far.
    fn live(&self, mut run: RunInfo) -> RunInfo {
        if let Some(a) = lock(&self.slot).as_ref().filter(|a| a.id == run.id) {
            run.ticks = a.ticks;
            run.frames = a.frames;
            run.flushed_ticks = a.flushed_ticks;
            run.size_bytes = a.file.size_bytes();
            run.dropped = self.dropped.load(Ordering::Relaxed);
        }
        run
    }

    /// Finish the active run: summary written, catalog updated, `run_stopped` sent.
    fn stop(&self, reason: &str) -> Result<RunInfo, RecordingError> {
        let run = lock(&self.slot)
            .take()
            .ok_or(RecordingError::NotRecording)?;
        self.active.store(false, Ordering::Relaxed);
        let id = run.id;
        let metrics = run.metrics.summary();
        let (ticks, frames) = (run.ticks, run.frames);
        let (status, reason, size_bytes) = match run.file.finish() {
            Ok(size) => ("completed", reason.to_string(), size),
            Err(e) => {
                // The chunks flushed before stay readable.
                let size = std::fs::metadata(self.dir.join("runs").join(format!("{id}.mcap")))
                    .map_or(0, |m| m.len());
                ("interrupted", format!("{reason}; not finished: {e}"), size)
            }
        };
        let dropped = self.dropped.load(Ordering::Relaxed);
        lock(&self.catalog).finish(
            id,
            &RunEnd {
                ended_unix_s: unix_now_s(),
                status,
                reason: &reason,
                metrics: &metrics,
                size_bytes,
                ticks,
                frames,
                dropped,
            },
        )?;
        tracing::info!(run = id, status, %reason, ticks, frames, dropped, "run stopped");
        self.publish(Event::RunStopped {
            run_id: id,
            status: status.into(),
            reason: reason.clone(),
        });
        let info = lock(&self.catalog)
            .get(id)?
            .ok_or(RecordingError::NoSuchRun { id })?;
        Ok(info)
    }

    /// Write one item to the active run; a limit reached or a failed write stops it.
    fn write(&self, item: Item) {
        if let Item::Stop { reason, done } = item {
            let _ = done.send(self.stop(&reason));
            return;
        }
        let mut slot = lock(&self.slot);
        let Some(run) = slot.as_mut() else { return };
        let outcome = match item {
            Item::Tick(t, frame) => self.write_tick(run, &t, frame.as_deref()),
            Item::Event(e, at_ns) => {
                let data = serde_json::to_vec(&e).unwrap_or_default();
                run.file.write(mcap_file::EVENTS, at_ns, &data)
            }
            Item::Command(c, at_ns) => {
                let data = c.to_string();
                run.file.write(mcap_file::COMMANDS, at_ns, data.as_bytes())
            }
            Item::Stop { .. } => Ok(()),
        };
        let size = run.file.size_bytes();
        let stop = match outcome {
            Err(e) => Some(format!("write_error: {e}")),
            Ok(()) if size as f64 > self.config.max_run_mb * 1e6 => Some("disk_limit".into()),
            Ok(()) if (run.others_bytes + size) as f64 > self.config.max_total_mb * 1e6 => {
                Some("total_disk_limit".into())
            }
            Ok(()) => None,
        };
        drop(slot);
        if let Some(reason) = stop {
            tracing::warn!(%reason, "recording stopped; the loop runs on");
            if let Err(e) = self.stop(&reason) {
                tracing::error!(error = %e, "could not stop the recording cleanly");
            }
        }
    }

    fn write_tick(
        &self,
        run: &mut ActiveRun,
        t: &Telemetry,
        frame: Option<&Frame>,
    ) -> Result<(), McapFileError> {
        let time_ns = if t.frame.captured_unix_ms > 0.0 {
            (t.frame.captured_unix_ms * 1e6) as u64
        } else {
            unix_now_ns()
        };
        let scene = tick_record::scene(t);
        let changed = run.last_scene.as_ref().is_none_or(|s| {
            s["waypoints_um"] != scene["waypoints_um"]
                || s["waypoints_closed"] != scene["waypoints_closed"]
                || s["planned_path_um"] != scene["planned_path_um"]
                || s["obstacles"] != scene["obstacles"]
                || s["calibration_transform"] != scene["calibration_transform"]
        });
        if changed {
            run.file
                .write(mcap_file::SCENE, time_ns, scene.to_string().as_bytes())?;
            run.metrics.set_path(t);
            run.last_scene = Some(scene);
        }
        let record = TickRecord::from_telemetry(t);
        run.metrics.note_calibration(t);
        run.metrics.push(&record);
        let data = serde_json::to_vec(&record).unwrap_or_default();
        run.file.write(mcap_file::TICK, time_ns, &data)?;
        run.ticks += 1;
        if let Some(frame) = frame {
            let due = run.frame_every > 0 && run.frames_seen % run.frame_every as u64 == 0;
            run.frames_seen += 1;
            if due {
                match crate::rig::image_file::encode_jpeg(frame, self.jpeg_quality) {
                    Ok(jpeg) => {
                        run.file.write_jpeg(time_ns, &jpeg)?;
                        run.frames += 1;
                    }
                    Err(e) => tracing::warn!(error = %e, "frame not recorded"),
                }
            }
        }
        Ok(())
    }

    /// Write out the current chunk when it is due.
    fn flush_due(&self) {
        let mut slot = lock(&self.slot);
        let Some(run) = slot.as_mut() else { return };
        if run.last_flush.elapsed().as_secs_f64() < self.config.flush_interval_s {
            return;
        }
        run.last_flush = Instant::now();
        let result = run.file.flush();
        if result.is_ok() {
            run.flushed_ticks = run.ticks;
        }
        let (id, size) = (run.id, run.file.size_bytes());
        drop(slot);
        match result {
            Ok(()) => {
                let _ = lock(&self.catalog).set_size(id, size);
            }
            Err(e) => {
                let _ = self.stop(&format!("write_error: {e}"));
            }
        }
    }
}

/// Writes what the queues bring: the events and commands waiting first, then the next tick
/// (or stop); flushes a chunk every `flush_interval_s`.
fn writer_thread(shared: Arc<Shared>, rx: Receiver<Item>, notes: Receiver<Item>) {
    let wait = Duration::from_secs_f64((shared.config.flush_interval_s * 0.25).clamp(0.01, 0.25));
    loop {
        let next = rx.recv_timeout(wait);
        while let Ok(note) = notes.try_recv() {
            shared.write(note);
        }
        match next {
            Ok(item) => shared.write(item),
            Err(RecvTimeoutError::Timeout) => {}
            Err(RecvTimeoutError::Disconnected) => break,
        }
        shared.flush_due();
    }
}
