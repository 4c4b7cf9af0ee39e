//! One run's MCAP file (<https://mcap.dev/spec>): the channels and their schemas, the writer
//! that counts what it wrote, and readers that accept a file a crash cut off.
//!
//! Channels (all JSON messages on JSON-Schema channels, so Foxglove opens the file as it is):
//!
//! | topic | schema | when |
//! | --- | --- | --- |
//! | `/camera` | `foxglove.CompressedImage` (the JPEG, base64 as Foxglove's JSON schema says) | every Nth frame |
//! | `/tick` | `microsteer.Tick` ([`super::tick_record::TickRecord`]) | every tick |
//! | `/scene` | `microsteer.Scene` (waypoints, planned path, obstacles) | at start and on change |
//! | `/events` | `microsteer.Event` (the loop's events, as on the WebSocket) | as they happen |
//! | `/commands` | `microsteer.Command` (who sent what, and the answer) | as they come |
//!
//! Log times are wall-clock Unix nanoseconds. Chunks are LZ4-compressed and written out every
//! `recording.flush_interval_s`, so a `kill -9` loses at most that much;
//! [`super::run_index::repair`] closes what a cut-off file holds into a complete one.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufWriter, Seek, SeekFrom, Write};
use std::path::Path;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

use base64::Engine;
use mcap::records::{MessageHeader, Metadata};
use serde_json::{json, Value};

pub const CAMERA: &str = "/camera";
pub const TICK: &str = "/tick";
pub const SCENE: &str = "/scene";
pub const EVENTS: &str = "/events";
pub const COMMANDS: &str = "/commands";

#[derive(Debug, thiserror::Error)]
pub enum McapFileError {
    #[error("recording file {path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("recording file: {0}")]
    Mcap(#[from] mcap::McapError),
    /// The file's records do not say where its messages are as they should.
    #[error("recording file: {0}")]
    Index(String),
    /// A file without its summary and footer (one a crash cut off, not yet repaired).
    #[error("recording file: not finished (no summary and footer)")]
    Unfinished,
}

impl McapFileError {
    /// A read of a file already open (its path is in the error that opened it).
    pub fn from_io(source: std::io::Error) -> McapFileError {
        McapFileError::Io {
            path: "<open run file>".into(),
            source,
        }
    }
}

/// A file writer that knows how many bytes it has written.
pub struct CountingFile {
    inner: BufWriter<File>,
    position: u64,
    /// The largest position written: the file's size [bytes].
    end: Arc<AtomicU64>,
}

impl Write for CountingFile {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        let n = self.inner.write(buf)?;
        self.position += n as u64;
        self.end.fetch_max(self.position, Ordering::Relaxed);
        Ok(n)
    }

    fn flush(&mut self) -> std::io::Result<()> {
        self.inner.flush()
    }
}

impl Seek for CountingFile {
    fn seek(&mut self, pos: SeekFrom) -> std::io::Result<u64> {
        self.position = self.inner.seek(pos)?;
        Ok(self.position)
    }
}

/// The `foxglove.CompressedImage` JSON Schema (Foxglove's schema, written out here).
pub fn compressed_image_schema() -> Value {
    json!({
        "title": "foxglove.CompressedImage",
        "description": "A compressed image",
        "type": "object",
        "properties": {
            "timestamp": {
                "type": "object",
                "title": "time",
                "properties": {
                    "sec": {"type": "integer", "minimum": 0},
                    "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999}
                }
            },
            "frame_id": {"type": "string"},
            "data": {"type": "string", "contentEncoding": "base64"},
            "format": {"type": "string"}
        }
    })
}

fn object_schema(title: &str, description: &str) -> Value {
    json!({"title": title, "description": description, "type": "object"})
}

/// Every channel's topic and JSON Schema (its `title` is the schema's name): the file's, and
/// Foxglove live's (`api::foxglove_live`), so both speak the same schemas.
pub fn channel_schemas() -> [(&'static str, Value); 5] {
    [
        (CAMERA, compressed_image_schema()),
        (TICK, super::tick_record::tick_schema()),
        (SCENE, super::tick_record::scene_schema()),
        (
            EVENTS,
            object_schema(
                "microsteer.Event",
                "A loop event, as on the WebSocket (`event` names it)",
            ),
        ),
        (
            COMMANDS,
            object_schema(
                "microsteer.Command",
                "A command: client, role, action, detail, ok, error",
            ),
        ),
    ]
}

/// A JPEG as a `foxglove.CompressedImage` message taken at `log_time_ns` (Unix [ns]).
pub fn compressed_image(log_time_ns: u64, jpeg: &[u8]) -> Value {
    json!({
        "timestamp": {"sec": log_time_ns / 1_000_000_000, "nsec": log_time_ns % 1_000_000_000},
        "frame_id": "camera",
        "format": "jpeg",
        "data": base64::engine::general_purpose::STANDARD.encode(jpeg),
    })
}

/// An open recording.
pub struct RunFile {
    writer: mcap::Writer<CountingFile>,
    channels: BTreeMap<&'static str, u16>,
    sequence: u32,
    /// Bytes of messages since the last chunk went out (not yet on disk).
    pending: u64,
    end: Arc<AtomicU64>,
    /// The file's length after the last flush: every byte before it is final (the writer only
    /// appends after it) and in the operating system's hands, so a reader may take this prefix
    /// while the run goes on.
    durable: u64,
}

impl RunFile {
    /// Create the file and its channels, and write the run's metadata.
    pub fn create(
        path: &Path,
        metadata: BTreeMap<String, String>,
    ) -> Result<RunFile, McapFileError> {
        let file = File::create(path).map_err(|source| McapFileError::Io {
            path: path.display().to_string(),
            source,
        })?;
        let end = Arc::new(AtomicU64::new(0));
        let counting = CountingFile {
            inner: BufWriter::with_capacity(1 << 16, file),
            position: 0,
            end: end.clone(),
        };
        let mut writer = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Lz4))
            .chunk_size(Some(16 << 20))
            .profile("")
            .library(concat!("microsteer ", env!("CARGO_PKG_VERSION")))
            .create(counting)?;
        let mut channels = BTreeMap::new();
        let none = BTreeMap::new();
        for (topic, schema) in channel_schemas() {
            let name = schema["title"].as_str().unwrap_or(topic).to_string();
            let id = writer.add_schema(&name, "jsonschema", schema.to_string().as_bytes())?;
            channels.insert(topic, writer.add_channel(id, topic, "json", &none)?);
        }
        writer.write_metadata(&Metadata {
            name: "microsteer.run".into(),
            metadata,
        })?;
        writer.flush()?;
        let durable = end.load(Ordering::Relaxed);
        Ok(RunFile {
            writer,
            channels,
            sequence: 0,
            pending: 0,
            end,
            durable,
        })
    }

    /// Write one message on `topic` at `log_time_ns`.
    pub fn write(
        &mut self,
        topic: &str,
        log_time_ns: u64,
        data: &[u8],
    ) -> Result<(), McapFileError> {
        let Some(&channel_id) = self.channels.get(topic) else {
            return Ok(());
        };
        self.sequence = self.sequence.wrapping_add(1);
        self.writer.write_to_known_channel(
            &MessageHeader {
                channel_id,
                sequence: self.sequence,
                log_time: log_time_ns,
                publish_time: log_time_ns,
            },
            data,
        )?;
        self.pending += data.len() as u64 + 31;
        Ok(())
    }

    /// Write a JPEG as a `foxglove.CompressedImage`.
    pub fn write_jpeg(&mut self, log_time_ns: u64, jpeg: &[u8]) -> Result<(), McapFileError> {
        let message = compressed_image(log_time_ns, jpeg);
        self.write(CAMERA, log_time_ns, message.to_string().as_bytes())
    }

    /// Finish the current chunk and hand it to the operating system.
    pub fn flush(&mut self) -> Result<(), McapFileError> {
        self.writer.flush()?;
        self.pending = 0;
        self.durable = self.end.load(Ordering::Relaxed);
        Ok(())
    }

    /// The length of the file's flushed prefix: whole chunks with their message indexes, which
    /// the writer never touches again ([`super::run_index::scan`] reads it as it is).
    pub fn durable_bytes(&self) -> u64 {
        self.durable
    }

    /// Bytes on disk plus those waiting in the current chunk (uncompressed): what the file will
    /// be at most after the next flush.
    pub fn size_bytes(&self) -> u64 {
        self.end.load(Ordering::Relaxed) + self.pending
    }

    /// Write the summary and close the file; its final size [bytes].
    pub fn finish(mut self) -> Result<u64, McapFileError> {
        self.writer.finish()?;
        let mut inner = self.writer.into_inner();
        inner.flush().map_err(|source| McapFileError::Io {
            path: "<run>".into(),
            source,
        })?;
        Ok(self.end.load(Ordering::Relaxed))
    }
}

/// One message read back.
pub struct ReadMessage {
    pub topic: String,
    pub log_time_ns: u64,
    pub data: Vec<u8>,
}

/// Every message of the file in `buf` in file order, up to where a crash cut it off; the flag
/// says whether the file was complete (no error before its end).
pub fn for_each_message(buf: &[u8], mut f: impl FnMut(&mcap::Message) -> bool) -> bool {
    let Ok(stream) = mcap::MessageStream::new(buf) else {
        return false;
    };
    for m in stream {
        match m {
            Ok(m) => {
                if !f(&m) {
                    return true;
                }
            }
            Err(_) => return false,
        }
    }
    true
}

/// The JPEG of a `/camera` message.
pub fn jpeg_of(data: &[u8]) -> Option<Vec<u8>> {
    let v: Value = serde_json::from_slice(data).ok()?;
    base64::engine::general_purpose::STANDARD
        .decode(v["data"].as_str()?)
        .ok()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_cut_off_file_is_read_up_to_the_cut() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("1.mcap");
        let mut f = RunFile::create(&path, BTreeMap::new()).unwrap();
        for k in 0..100u64 {
            f.write(TICK, k * 1000, format!("{{\"tick\": {k}}}").as_bytes())
                .unwrap();
            if k == 49 {
                f.write_jpeg(k * 1000, &[0xff, 0xd8, 1, 2, 3]).unwrap();
                f.flush().unwrap();
            }
        }
        // Killed before the second chunk went out: only the first 50 ticks are on disk.
        std::mem::forget(f);
        let buf = std::fs::read(&path).unwrap();
        let (mut ticks, mut jpeg) = (0, None);
        assert!(!for_each_message(&buf, |m| {
            ticks += (m.channel.topic == TICK) as u32;
            if m.channel.topic == CAMERA {
                jpeg = jpeg_of(&m.data);
            }
            true
        }));
        assert_eq!(ticks, 50);
        assert_eq!(jpeg.unwrap(), vec![0xff, 0xd8, 1, 2, 3]);
    }
}
