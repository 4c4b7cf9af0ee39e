//! What the replay endpoints answer, produced piece by piece from a [`RunReader`]: one chunk
//! of the recording read, decompressed and turned into output per piece, so that memory holds
//! one chunk and one piece, whatever the run's length (issue 24 finding 5: every read used to
//! take the whole file into memory, and a dozen of them 866 MB).
//!
//! - [`CsvExport`]: `samples.csv`, a header then the rows of each chunk's ticks;
//! - [`TimelineExport`]: the timeline's JSON, its ticks written as they come (their recorded
//!   JSON, not re-encoded), the scenes and frame numbers (small) at the end;
//! - [`SnapshotExport`]: the MCAP file of a run still recording, its flushed prefix read from
//!   disk in pieces, then the summary and footer written for it.
//!
//! Each piece is blocking work (file reads, decompression); the API runs it off the async
//! workers, one piece at a time, under the recorder's bound on concurrent replay reads.

use serde::Deserialize;
use serde_json::{json, Value};

use super::mcap_file::{self, McapFileError};
use super::run_index::{summary_tail, RunReader};
use super::tick_record;

/// The next piece of an answer (`None`: it is complete).
pub trait Export: Send + 'static {
    fn next_piece(&mut self) -> Result<Option<Vec<u8>>, McapFileError>;
}

/// `samples.csv`: one row per tick, the header naming each column with its unit.
pub struct CsvExport {
    reader: RunReader,
    tick: Option<u16>,
    chunks: std::vec::IntoIter<usize>,
    header_sent: bool,
}

impl CsvExport {
    pub fn new(reader: RunReader) -> CsvExport {
        let tick = reader.index.channel_id(mcap_file::TICK);
        let chunks = tick.map_or_else(Vec::new, |id| reader.chunks_with(&[id]));
        CsvExport {
            reader,
            tick,
            chunks: chunks.into_iter(),
            header_sent: false,
        }
    }
}

impl Export for CsvExport {
    fn next_piece(&mut self) -> Result<Option<Vec<u8>>, McapFileError> {
        if !self.header_sent {
            self.header_sent = true;
            let mut out = tick_record::csv_header();
            out.push('\n');
            return Ok(Some(out.into_bytes()));
        }
        let (Some(tick), Some(k)) = (self.tick, self.chunks.next()) else {
            return Ok(None);
        };
        let mut out = String::new();
        self.reader.each_message(k, |channel, _, data| {
            if channel == tick {
                if let Ok(v) = serde_json::from_slice::<Value>(data) {
                    out.push_str(&tick_record::csv_row(&v));
                    out.push('\n');
                }
            }
            true
        })?;
        Ok(Some(out.into_bytes()))
    }
}

/// Only the tick number of a tick record; parsing into it checks that the record is JSON.
#[derive(Deserialize)]
struct TickNumber {
    #[serde(default)]
    tick: Option<u64>,
}

/// The timeline: `{run, every, ticks: [every Nth tick record, the last always], scenes: [scene
/// with the tick it took effect at], frames: [{n, tick}]}`. Frames and scenes share their
/// tick's log time; a scene is written just before the tick that carries it.
pub struct TimelineExport {
    reader: RunReader,
    every: u64,
    head: Option<Vec<u8>>,
    channels: Channels,
    chunks: std::vec::IntoIter<usize>,
    state: TimelineState,
    done: bool,
}

#[derive(Clone, Copy)]
struct Channels {
    tick: Option<u16>,
    scene: Option<u16>,
    camera: Option<u16>,
}

#[derive(Default)]
struct TimelineState {
    ticks_written: u64,
    last_tick: Option<u64>,
    last_kept: Option<u64>,
    /// The last tick seen when it was not kept, with its tick number: written at the end
    /// unless a later one is kept.
    pending_last: Option<(Option<u64>, Vec<u8>)>,
    pending_scene: Option<Value>,
    scenes: Vec<Value>,
    /// The tick each recorded frame was taken at.
    frame_ticks: Vec<Option<u64>>,
}

impl TimelineExport {
    /// `run` is the catalog's entry, written first; `every` ≥ 1.
    pub fn new(reader: RunReader, run: &Value, every: u64) -> TimelineExport {
        let every = every.max(1);
        let channels = Channels {
            tick: reader.index.channel_id(mcap_file::TICK),
            scene: reader.index.channel_id(mcap_file::SCENE),
            camera: reader.index.channel_id(mcap_file::CAMERA),
        };
        let wanted: Vec<u16> = [channels.tick, channels.scene, channels.camera]
            .into_iter()
            .flatten()
            .collect();
        let chunks = reader.chunks_with(&wanted);
        let head = format!("{{\"run\":{run},\"every\":{every},\"ticks\":[").into_bytes();
        TimelineExport {
            reader,
            every,
            head: Some(head),
            channels,
            chunks: chunks.into_iter(),
            state: TimelineState::default(),
            done: false,
        }
    }

    fn push_tick(out: &mut Vec<u8>, state: &mut TimelineState, data: &[u8]) {
        if state.ticks_written > 0 {
            out.push(b',');
        }
        out.extend_from_slice(data);
        state.ticks_written += 1;
    }

    fn tail(&mut self) -> Vec<u8> {
        let s = &mut self.state;
        let mut out = Vec::new();
        if let Some((tick, data)) = s.pending_last.take() {
            if tick != s.last_kept {
                Self::push_tick(&mut out, s, &data);
            }
        }
        let frames: Vec<Value> = s
            .frame_ticks
            .iter()
            .enumerate()
            .map(|(n, tick)| json!({"n": n, "tick": tick}))
            .collect();
        out.extend_from_slice(
            format!(
                "],\"scenes\":{},\"frames\":{}}}",
                Value::Array(std::mem::take(&mut s.scenes)),
                Value::Array(frames)
            )
            .as_bytes(),
        );
        out
    }
}

impl Export for TimelineExport {
    fn next_piece(&mut self) -> Result<Option<Vec<u8>>, McapFileError> {
        if let Some(head) = self.head.take() {
            return Ok(Some(head));
        }
        if self.done {
            return Ok(None);
        }
        let Some(k) = self.chunks.next() else {
            self.done = true;
            return Ok(Some(self.tail()));
        };
        let (ch, every) = (self.channels, self.every);
        let s = &mut self.state;
        let mut out = Vec::new();
        self.reader.each_message(k, |channel, _, data| {
            if Some(channel) == ch.tick {
                let Ok(number) = serde_json::from_slice::<TickNumber>(data) else {
                    return true;
                };
                let tick = number.tick.unwrap_or(0);
                s.last_tick = Some(tick);
                if let Some(mut scene) = s.pending_scene.take() {
                    scene["tick"] = tick.into();
                    s.scenes.push(scene);
                }
                if s.ticks_written == 0 || tick % every == 0 {
                    Self::push_tick(&mut out, s, data);
                    s.last_kept = Some(tick);
                    s.pending_last = None;
                } else {
                    s.pending_last = Some((Some(tick), data.to_vec()));
                }
            } else if Some(channel) == ch.scene {
                s.pending_scene = serde_json::from_slice::<Value>(data).ok();
            } else if Some(channel) == ch.camera {
                s.frame_ticks.push(s.last_tick);
            }
            true
        })?;
        Ok(Some(out))
    }
}

/// The MCAP file of a run still recording: the bytes the writer has flushed (whole chunks, as
/// they are on disk), then a data end record, a summary and a footer for exactly those.
pub struct SnapshotExport {
    reader: RunReader,
    at: u64,
    tail: Option<Vec<u8>>,
}

/// How much of the file one piece carries [bytes].
const SNAPSHOT_PIECE: u64 = 256 * 1024;

impl SnapshotExport {
    pub fn new(reader: RunReader) -> Result<SnapshotExport, McapFileError> {
        let tail = summary_tail(reader.data_end, &reader.index)?;
        Ok(SnapshotExport {
            reader,
            at: 0,
            tail: Some(tail),
        })
    }

    /// The whole answer's length [bytes].
    pub fn len(&self) -> u64 {
        self.reader.data_end + self.tail.as_ref().map_or(0, |t| t.len() as u64)
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

impl Export for SnapshotExport {
    fn next_piece(&mut self) -> Result<Option<Vec<u8>>, McapFileError> {
        let end = self.reader.data_end;
        if self.at < end {
            let n = (end - self.at).min(SNAPSHOT_PIECE);
            let mut buf = vec![0; n as usize];
            self.reader
                .read_at(&mut buf, self.at)
                .map_err(McapFileError::from_io)?;
            self.at += n;
            return Ok(Some(buf));
        }
        Ok(self.tail.take())
    }
}

/// The whole of an export, for callers that want it in memory (tests, small runs).
pub fn collect(mut export: impl Export) -> Result<Vec<u8>, McapFileError> {
    let mut out = Vec::new();
    while let Some(piece) = export.next_piece()? {
        out.extend_from_slice(&piece);
    }
    Ok(out)
}
