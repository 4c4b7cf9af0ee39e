//! A run's MCAP file read by its index, never whole (<https://mcap.dev/spec>): where its chunks
//! are, which channels each holds and how many messages, taken from the file's summary (a
//! finished file) or from a scan of its top-level records (a file still growing, or cut off by a
//! crash). Only record headers and message-index headers are read to build it; a chunk is read
//! and decompressed only when its messages are wanted (or, once, to find the channels a chunk
//! defines). On that index:
//!
//! - replay reads take one chunk at a time ([`RunReader`]);
//! - a run still recording is downloaded as its flushed prefix followed by a summary and footer
//!   written for that snapshot ([`summary_tail`]), the file on disk untouched;
//! - a file a crash cut off is repaired in place ([`repair`]): cut after its last whole chunk
//!   and given a summary and footer;
//! - a file is rewritten with its metadata edited ([`rewrite_metadata`]: the secrets scrub),
//!   every chunk copied byte for byte, to a temporary file that replaces it once synced.
//!
//! Records are encoded with the `mcap` crate's own record types (their `binrw` encodings), so
//! what is written here is what its writer writes.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{Cursor, Read, Seek, Write};
use std::os::unix::fs::FileExt;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use binrw::{BinRead, BinWrite};
use mcap::records::{
    op, AttachmentHeader, AttachmentIndex, ChunkHeader, ChunkIndex, DataEnd, Metadata,
    MetadataIndex, Record, SchemaHeader, Statistics, SummaryOffset,
};

use super::mcap_file::McapFileError;

/// An opcode and a record length.
const RECORD_PREFIX: u64 = 1 + 8;

/// What the writer leaves as a chunk's length until the chunk is finished (`mcap`'s placeholder).
const UNFINISHED_LENGTH: u64 = u64::MAX;

/// The footer record and the end magic.
const FOOTER_AND_MAGIC: u64 = RECORD_PREFIX + 8 + 8 + 4 + 8;

fn io_error(path: &Path) -> impl Fn(std::io::Error) -> McapFileError + '_ {
    move |source| McapFileError::Io {
        path: path.display().to_string(),
        source,
    }
}

fn bad(message: impl Into<String>) -> McapFileError {
    McapFileError::Index(message.into())
}

/// One chunk and where its message indexes are.
#[derive(Clone, Debug)]
pub struct ChunkEntry {
    pub index: ChunkIndex,
    /// Messages per channel in this chunk (from its message indexes, or from the chunk itself
    /// when it has none).
    pub counts: BTreeMap<u16, u64>,
}

/// Where a file's messages are.
#[derive(Clone, Debug, Default)]
pub struct RunIndex {
    pub schemas: BTreeMap<u16, Arc<mcap::Schema<'static>>>,
    pub channels: BTreeMap<u16, Arc<mcap::Channel<'static>>>,
    /// In file order.
    pub chunks: Vec<ChunkEntry>,
    pub metadata: Vec<MetadataIndex>,
    pub attachments: Vec<AttachmentIndex>,
}

impl RunIndex {
    /// The channel on `topic`, if the file has one.
    pub fn channel_id(&self, topic: &str) -> Option<u16> {
        self.channels
            .values()
            .find(|c| c.topic == topic)
            .map(|c| c.id)
    }

    /// Messages on `channel` in the whole file.
    pub fn count(&self, channel: u16) -> u64 {
        self.chunks
            .iter()
            .map(|c| c.counts.get(&channel).copied().unwrap_or(0))
            .sum()
    }

    /// The last message's log time [ns] (0 without messages).
    pub fn last_log_time(&self) -> u64 {
        self.chunks
            .iter()
            .filter(|c| c.counts.values().any(|&n| n > 0))
            .map(|c| c.index.message_end_time)
            .max()
            .unwrap_or(0)
    }

    /// The index a finished file's summary gives (`None` when it has no summary or no footer):
    /// reads the footer, the summary section and the message indexes' headers only.
    pub fn from_summary(file: &mut File) -> Option<RunIndex> {
        let summary = read_summary(file)?;
        let mut chunks: Vec<ChunkEntry> = summary
            .chunk_indexes
            .into_iter()
            .map(|index| ChunkEntry {
                index,
                counts: BTreeMap::new(),
            })
            .collect();
        chunks.sort_by_key(|c| c.index.chunk_start_offset);
        let mut index = RunIndex {
            schemas: summary.schemas.into_iter().collect(),
            channels: summary.channels.into_iter().collect(),
            chunks,
            metadata: summary.metadata_indexes,
            attachments: summary.attachment_indexes,
        };
        // The per-chunk counts come from the message indexes' headers (a few bytes each).
        let at = At(file);
        for k in 0..index.chunks.len() {
            let counts = at
                .counts_from_message_indexes(&index.chunks[k].index)
                .ok()?;
            index.chunks[k].counts = match counts {
                Some(c) => c,
                None => at.chunk_contents(&index.chunks[k].index).ok()?.counts,
            };
        }
        Some(index)
    }
}

/// A finished file's summary section, through the crate's sans-io summary reader: the footer
/// and the summary only (`None` without them).
pub fn read_summary(file: &mut File) -> Option<mcap::Summary> {
    use mcap::sans_io::summary_reader::{SummaryReadEvent, SummaryReader, SummaryReaderOptions};
    let size = file.metadata().ok()?.len();
    let mut reader =
        SummaryReader::new_with_options(SummaryReaderOptions::default().with_file_size(size));
    while let Some(event) = reader.next_event() {
        match event.ok()? {
            SummaryReadEvent::ReadRequest(need) => {
                let n = file.read(reader.insert(need)).ok()?;
                reader.notify_read(n);
            }
            SummaryReadEvent::SeekRequest(to) => {
                let at = file.seek(to).ok()?;
                reader.notify_seeked(at);
            }
        }
    }
    reader.finish()
}

/// Positioned reads of a file.
struct At<'a>(&'a File);

impl At<'_> {
    fn bytes(&self, offset: u64, len: usize) -> std::io::Result<Vec<u8>> {
        let mut buf = vec![0; len];
        self.0.read_exact_at(&mut buf, offset)?;
        Ok(buf)
    }

    /// The opcode and length of the record at `offset`.
    fn prefix(&self, offset: u64) -> std::io::Result<(u8, u64)> {
        let mut buf = [0u8; RECORD_PREFIX as usize];
        self.0.read_exact_at(&mut buf, offset)?;
        let len = u64::from_le_bytes(buf[1..9].try_into().expect("8 bytes"));
        Ok((buf[0], len))
    }

    /// A chunk's counts from the headers of its message indexes: `None` when it has none.
    fn counts_from_message_indexes(
        &self,
        chunk: &ChunkIndex,
    ) -> Result<Option<BTreeMap<u16, u64>>, McapFileError> {
        if chunk.message_index_offsets.is_empty() {
            return Ok(None);
        }
        let mut counts = BTreeMap::new();
        for (&channel, &offset) in &chunk.message_index_offsets {
            let (opcode, len) = self.prefix(offset).map_err(McapFileError::from_io)?;
            if opcode != op::MESSAGE_INDEX || len < 6 {
                return Err(bad(format!("no message index at {offset}")));
            }
            counts.insert(channel, (len - 6) / 16);
        }
        Ok(Some(counts))
    }

    /// Read and decompress a chunk, handing each record inside it to `f` with its offset in
    /// the decompressed chunk (as message indexes give it); false stops. The chunk is fed to the
    /// crate's sans-io reader, which decompresses it and checks its CRC.
    fn each_record_in_chunk(
        &self,
        chunk: &ChunkIndex,
        mut f: impl FnMut(u64, Record<'_>) -> Result<bool, McapFileError>,
    ) -> Result<(), McapFileError> {
        use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};
        if chunk.chunk_length < RECORD_PREFIX {
            return Err(bad("a chunk shorter than its header"));
        }
        let bytes = self
            .bytes(chunk.chunk_start_offset, chunk.chunk_length as usize)
            .map_err(McapFileError::from_io)?;
        if bytes[0] != op::CHUNK {
            return Err(bad(format!(
                "no chunk at {} as indexed",
                chunk.chunk_start_offset
            )));
        }
        let mut reader = LinearReader::new_with_options(
            LinearReaderOptions::default()
                .with_skip_start_magic(true)
                .with_skip_end_magic(true)
                .with_validate_chunk_crcs(true),
        );
        let mut input = &bytes[..];
        let mut offset = 0u64;
        while let Some(event) = reader.next_event() {
            match event? {
                LinearReadEvent::ReadRequest(need) => {
                    let n = need.min(input.len());
                    reader.insert(n).copy_from_slice(&input[..n]);
                    reader.notify_read(n);
                    input = &input[n..];
                }
                LinearReadEvent::Record { opcode, data } => {
                    let len = RECORD_PREFIX + data.len() as u64;
                    if !f(offset, mcap::parse_record(opcode, data)?)? {
                        break;
                    }
                    offset += len;
                }
            }
        }
        Ok(())
    }

    /// What a chunk defines and holds: its schemas, channels and messages per channel, and a
    /// message index (log time, offset) per channel.
    fn chunk_contents(&self, chunk: &ChunkIndex) -> Result<ChunkContents, McapFileError> {
        let mut out = ChunkContents::default();
        self.each_record_in_chunk(chunk, |offset, record| {
            match record {
                Record::Schema { header, data } => out.schemas.push((header, data.into_owned())),
                Record::Channel(c) => out.channels.push(c),
                Record::Message { header, .. } => {
                    *out.counts.entry(header.channel_id).or_default() += 1;
                    out.entries.entry(header.channel_id).or_default().push(
                        mcap::records::MessageIndexEntry {
                            log_time: header.log_time,
                            offset,
                        },
                    );
                }
                _ => {}
            }
            Ok(true)
        })?;
        Ok(out)
    }
}

#[derive(Default)]
struct ChunkContents {
    schemas: Vec<(SchemaHeader, Vec<u8>)>,
    channels: Vec<mcap::records::Channel>,
    counts: BTreeMap<u16, u64>,
    entries: BTreeMap<u16, Vec<mcap::records::MessageIndexEntry>>,
}

/// One top-level record of the data section, as the scan found it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct TopRecord {
    pub offset: u64,
    /// Opcode, length and body [bytes].
    pub len: u64,
    pub opcode: u8,
}

/// What a scan of the top-level records found.
#[derive(Debug)]
pub struct Scan {
    pub index: RunIndex,
    /// The data section's records in file order (no data end, summary or footer).
    pub records: Vec<TopRecord>,
    /// Where the data section ends: the end of its last whole record, or the start of its data
    /// end record.
    pub data_end: u64,
    /// The file ends in a footer after a data end record: nothing to repair.
    pub finished: bool,
}

/// Scan the file's top-level records up to `limit` bytes (a live run's flushed length, or the
/// file's size): record headers, chunk headers and message-index headers only. Stops at the
/// data end record, at a chunk the writer has not finished (its placeholder length) or at a
/// record cut off by `limit`.
pub fn scan(file: &File, limit: u64) -> Result<Scan, McapFileError> {
    let at = At(file);
    let magic = at
        .bytes(0, mcap::MAGIC.len())
        .map_err(|_| bad("not an MCAP file (too short)"))?;
    if magic != mcap::MAGIC {
        return Err(bad("not an MCAP file (no magic)"));
    }
    let mut index = RunIndex::default();
    let mut records = Vec::new();
    let mut pos = mcap::MAGIC.len() as u64;
    let mut finished = false;
    let mut data_end = pos;
    while pos + RECORD_PREFIX <= limit {
        let (opcode, len) = at.prefix(pos).map_err(McapFileError::from_io)?;
        // A chunk the writer had not finished, a record cut short, or no record at all (opcode
        // 0 is no record's: zeros a crash left, say): the data section ends here.
        if opcode == 0 || len == UNFINISHED_LENGTH || len > limit - pos - RECORD_PREFIX {
            break;
        }
        let total = RECORD_PREFIX + len;
        let body_at = pos + RECORD_PREFIX;
        match opcode {
            op::DATA_END => {
                data_end = pos;
                finished = footer_is_whole(&at, limit)?;
                return finish_scan(&at, index, records, data_end, finished);
            }
            op::FOOTER => {
                data_end = pos;
                return finish_scan(&at, index, records, data_end, false);
            }
            op::CHUNK => {
                let head = at
                    .bytes(body_at, len.min(4096) as usize)
                    .map_err(McapFileError::from_io)?;
                let header = ChunkHeader::read_le(&mut Cursor::new(&head))
                    .map_err(|e| bad(format!("chunk header at {pos}: {e}")))?;
                index.chunks.push(ChunkEntry {
                    index: ChunkIndex {
                        message_start_time: header.message_start_time,
                        message_end_time: header.message_end_time,
                        chunk_start_offset: pos,
                        chunk_length: total,
                        message_index_offsets: BTreeMap::new(),
                        message_index_length: 0,
                        compression: header.compression,
                        compressed_size: header.compressed_size,
                        uncompressed_size: header.uncompressed_size,
                    },
                    counts: BTreeMap::new(),
                });
            }
            op::MESSAGE_INDEX => {
                let Some(chunk) = index.chunks.last_mut() else {
                    return Err(bad(format!("a message index before any chunk at {pos}")));
                };
                if len < 6 {
                    return Err(bad(format!("a message index too short at {pos}")));
                }
                let id = at.bytes(body_at, 2).map_err(McapFileError::from_io)?;
                let channel = u16::from_le_bytes([id[0], id[1]]);
                chunk.index.message_index_offsets.insert(channel, pos);
                chunk.index.message_index_length += total;
                chunk.counts.insert(channel, (len - 6) / 16);
            }
            op::METADATA => {
                let head = at
                    .bytes(body_at, len.min(4 + 1024) as usize)
                    .map_err(McapFileError::from_io)?;
                let name = read_string(&head).unwrap_or_default();
                index.metadata.push(MetadataIndex {
                    offset: pos,
                    length: total,
                    name,
                });
            }
            op::ATTACHMENT => {
                let head = at
                    .bytes(body_at, len.min(4096) as usize)
                    .map_err(McapFileError::from_io)?;
                let mut c = Cursor::new(&head);
                let h = AttachmentHeader::read_le(&mut c)
                    .map_err(|e| bad(format!("attachment at {pos}: {e}")))?;
                let data_size = u64::read_le(&mut c).unwrap_or(0);
                index.attachments.push(AttachmentIndex {
                    offset: pos,
                    length: total,
                    log_time: h.log_time,
                    create_time: h.create_time,
                    data_size,
                    name: h.name,
                    media_type: h.media_type,
                });
            }
            op::SCHEMA | op::CHANNEL => {
                let body = at
                    .bytes(body_at, len as usize)
                    .map_err(McapFileError::from_io)?;
                add_definition(&mut index, mcap::parse_record(opcode, &body)?)?;
            }
            op::MESSAGE => {
                return Err(bad(
                    "a message outside any chunk: only chunked files are read here",
                ));
            }
            _ => {}
        }
        records.push(TopRecord {
            offset: pos,
            len: total,
            opcode,
        });
        pos += total;
        data_end = pos;
    }
    finish_scan(&at, index, records, data_end, finished)
}

/// Whether a footer and the end magic close the file at `size`.
fn footer_is_whole(at: &At<'_>, size: u64) -> Result<bool, McapFileError> {
    if size < FOOTER_AND_MAGIC + mcap::MAGIC.len() as u64 {
        return Ok(false);
    }
    let tail = at
        .bytes(size - FOOTER_AND_MAGIC, FOOTER_AND_MAGIC as usize)
        .map_err(McapFileError::from_io)?;
    Ok(tail[0] == op::FOOTER && tail[tail.len() - 8..] == *mcap::MAGIC)
}

fn read_string(buf: &[u8]) -> Option<String> {
    let n = u32::from_le_bytes(buf.get(..4)?.try_into().ok()?) as usize;
    String::from_utf8(buf.get(4..4 + n)?.to_vec()).ok()
}

fn add_definition(index: &mut RunIndex, record: Record<'_>) -> Result<(), McapFileError> {
    match record {
        Record::Schema { header, data } => {
            add_schema(index, header, data.into_owned());
            Ok(())
        }
        Record::Channel(c) => add_channel(index, c),
        _ => Ok(()),
    }
}

fn add_schema(index: &mut RunIndex, header: SchemaHeader, data: Vec<u8>) {
    index.schemas.entry(header.id).or_insert_with(|| {
        Arc::new(mcap::Schema {
            id: header.id,
            name: header.name,
            encoding: header.encoding,
            data: data.into(),
        })
    });
}

fn add_channel(index: &mut RunIndex, c: mcap::records::Channel) -> Result<(), McapFileError> {
    let schema = match c.schema_id {
        0 => None,
        id => Some(index.schemas.get(&id).cloned().ok_or_else(|| {
            bad(format!(
                "channel {} names schema {id}, defined nowhere before",
                c.topic
            ))
        })?),
    };
    index.channels.entry(c.id).or_insert_with(|| {
        Arc::new(mcap::Channel {
            id: c.id,
            topic: c.topic,
            schema,
            message_encoding: c.message_encoding,
            metadata: c.metadata,
        })
    });
    Ok(())
}

/// The channels the chunks define: a chunk is decompressed when it has no message index (a
/// chunk of definitions only, as the first one the writer makes) or indexes a channel not yet
/// defined. Our writer defines every channel in its first chunk, so a scan decompresses one.
fn finish_scan(
    at: &At<'_>,
    mut index: RunIndex,
    records: Vec<TopRecord>,
    data_end: u64,
    finished: bool,
) -> Result<Scan, McapFileError> {
    let mut opened = vec![false; index.chunks.len()];
    for (k, was_opened) in opened.iter_mut().enumerate() {
        let chunk = &index.chunks[k];
        let unknown = chunk.index.message_index_offsets.is_empty()
            || chunk
                .counts
                .keys()
                .any(|id| !index.channels.contains_key(id));
        if unknown {
            open_chunk(at, &mut index, k)?;
            *was_opened = true;
        }
    }
    // A channel defined in a chunk that was not opened (a writer that defines channels as it
    // goes): open them all.
    let undefined = |index: &RunIndex| {
        index
            .chunks
            .iter()
            .any(|c| c.counts.keys().any(|id| !index.channels.contains_key(id)))
    };
    if undefined(&index) {
        for (k, _) in opened.iter().enumerate().filter(|(_, &o)| !o) {
            open_chunk(at, &mut index, k)?;
        }
        if undefined(&index) {
            return Err(bad("messages on a channel the file never defines"));
        }
    }
    Ok(Scan {
        index,
        records,
        data_end,
        finished,
    })
}

fn open_chunk(at: &At<'_>, index: &mut RunIndex, k: usize) -> Result<(), McapFileError> {
    let contents = at.chunk_contents(&index.chunks[k].index)?;
    for (header, data) in contents.schemas {
        add_schema(index, header, data);
    }
    for c in contents.channels {
        add_channel(index, c)?;
    }
    if index.chunks[k].index.message_index_offsets.is_empty() {
        index.chunks[k].counts = contents.counts;
    }
    Ok(())
}

/// Append one record (opcode, length, body) to `out`.
fn encode_record(out: &mut Vec<u8>, record: &Record<'_>) -> Result<(), McapFileError> {
    let mut body = Cursor::new(Vec::new());
    let opcode = match record {
        Record::Schema { header, data } => {
            header.write_le(&mut body).map_err(binrw_error)?;
            body.write_all(&(data.len() as u32).to_le_bytes())
                .map_err(McapFileError::from_io)?;
            body.write_all(data).map_err(McapFileError::from_io)?;
            op::SCHEMA
        }
        Record::Channel(c) => {
            c.write_le(&mut body).map_err(binrw_error)?;
            op::CHANNEL
        }
        Record::Statistics(s) => {
            s.write_le(&mut body).map_err(binrw_error)?;
            op::STATISTICS
        }
        Record::ChunkIndex(c) => {
            c.write_le(&mut body).map_err(binrw_error)?;
            op::CHUNK_INDEX
        }
        Record::AttachmentIndex(a) => {
            a.write_le(&mut body).map_err(binrw_error)?;
            op::ATTACHMENT_INDEX
        }
        Record::Metadata(m) => {
            m.write_le(&mut body).map_err(binrw_error)?;
            op::METADATA
        }
        Record::MetadataIndex(m) => {
            m.write_le(&mut body).map_err(binrw_error)?;
            op::METADATA_INDEX
        }
        Record::MessageIndex(m) => {
            m.write_le(&mut body).map_err(binrw_error)?;
            op::MESSAGE_INDEX
        }
        Record::SummaryOffset(s) => {
            s.write_le(&mut body).map_err(binrw_error)?;
            op::SUMMARY_OFFSET
        }
        Record::DataEnd(d) => {
            d.write_le(&mut body).map_err(binrw_error)?;
            op::DATA_END
        }
        other => return Err(bad(format!("cannot write a record {:#x}", other.opcode()))),
    };
    let body = body.into_inner();
    out.push(opcode);
    out.extend_from_slice(&(body.len() as u64).to_le_bytes());
    out.extend_from_slice(&body);
    Ok(())
}

fn binrw_error(e: binrw::Error) -> McapFileError {
    bad(format!("encoding a record: {e}"))
}

/// What closes a data section that ends at `data_end` (exclusive) with `index`: a data end
/// record, the summary (schemas, channels, statistics, chunk, attachment and metadata indexes),
/// the summary offsets, the footer with the summary's CRC, and the end magic, as `mcap`'s
/// writer writes them. The data section's CRC is given as 0 ("not available", as the spec
/// allows): the bytes before are not read to compute it.
pub fn summary_tail(data_end: u64, index: &RunIndex) -> Result<Vec<u8>, McapFileError> {
    let mut out = Vec::new();
    encode_record(
        &mut out,
        &Record::DataEnd(DataEnd {
            data_section_crc: 0,
        }),
    )?;
    let summary_start = data_end + out.len() as u64;
    let mut offsets = Vec::new();
    let mut group = |out: &mut Vec<u8>,
                     opcode: u8,
                     records: &mut dyn Iterator<Item = Record<'static>>|
     -> Result<(), McapFileError> {
        let start = out.len();
        for r in records {
            encode_record(out, &r)?;
        }
        if out.len() > start {
            offsets.push(SummaryOffset {
                group_opcode: opcode,
                group_start: data_end + start as u64,
                group_length: (out.len() - start) as u64,
            });
        }
        Ok(())
    };
    group(
        &mut out,
        op::SCHEMA,
        &mut index.schemas.values().map(|s| Record::Schema {
            header: SchemaHeader {
                id: s.id,
                name: s.name.clone(),
                encoding: s.encoding.clone(),
            },
            data: s.data.clone().into_owned().into(),
        }),
    )?;
    group(
        &mut out,
        op::CHANNEL,
        &mut index.channels.values().map(|c| {
            Record::Channel(mcap::records::Channel {
                id: c.id,
                schema_id: c.schema.as_ref().map_or(0, |s| s.id),
                topic: c.topic.clone(),
                message_encoding: c.message_encoding.clone(),
                metadata: c.metadata.clone(),
            })
        }),
    )?;
    let mut channel_message_counts = BTreeMap::new();
    for c in &index.chunks {
        for (&id, &n) in &c.counts {
            *channel_message_counts.entry(id).or_insert(0u64) += n;
        }
    }
    let with_messages = || {
        index
            .chunks
            .iter()
            .filter(|c| c.counts.values().any(|&n| n > 0))
    };
    let stats = Statistics {
        message_count: channel_message_counts.values().sum(),
        schema_count: index.schemas.len() as u16,
        channel_count: index.channels.len() as u32,
        attachment_count: index.attachments.len() as u32,
        metadata_count: index.metadata.len() as u32,
        chunk_count: index.chunks.len() as u32,
        message_start_time: with_messages()
            .map(|c| c.index.message_start_time)
            .min()
            .unwrap_or(0),
        message_end_time: with_messages()
            .map(|c| c.index.message_end_time)
            .max()
            .unwrap_or(0),
        channel_message_counts,
    };
    group(
        &mut out,
        op::STATISTICS,
        &mut std::iter::once(Record::Statistics(stats)),
    )?;
    group(
        &mut out,
        op::CHUNK_INDEX,
        &mut index
            .chunks
            .iter()
            .map(|c| Record::ChunkIndex(c.index.clone())),
    )?;
    group(
        &mut out,
        op::ATTACHMENT_INDEX,
        &mut index
            .attachments
            .iter()
            .map(|a| Record::AttachmentIndex(a.clone())),
    )?;
    group(
        &mut out,
        op::METADATA_INDEX,
        &mut index
            .metadata
            .iter()
            .map(|m| Record::MetadataIndex(m.clone())),
    )?;
    let summary_offset_start = data_end + out.len() as u64;
    for o in offsets {
        encode_record(&mut out, &Record::SummaryOffset(o))?;
    }
    // The footer: its CRC covers the summary section up to and including the footer's
    // summary_offset_start field.
    out.push(op::FOOTER);
    out.extend_from_slice(&(8u64 + 8 + 4).to_le_bytes());
    out.extend_from_slice(&summary_start.to_le_bytes());
    out.extend_from_slice(&summary_offset_start.to_le_bytes());
    let crc_from = (summary_start - data_end) as usize;
    let crc = crc32fast::hash(&out[crc_from..]);
    out.extend_from_slice(&crc.to_le_bytes());
    out.extend_from_slice(mcap::MAGIC);
    Ok(out)
}

/// What [`repair`] did.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Repaired {
    /// Bytes cut off the end (a chunk the writer had not finished, a record cut short).
    pub cut_bytes: u64,
    /// The file's size afterwards [bytes].
    pub size_bytes: u64,
}

/// Close a file that a crash cut off (no data end, summary or footer) in place: keep every
/// whole chunk (the last one checked against its CRC, and its message indexes rebuilt from it
/// when they were not all written), cut what follows, and append a summary and footer. Nothing
/// before the cut is changed, so a crash during the repair leaves a file the next repair
/// handles the same way. A finished file is left alone (`None`).
pub fn repair(path: &Path) -> Result<Option<(Repaired, RunIndex)>, McapFileError> {
    let io = io_error(path);
    let file = std::fs::OpenOptions::new()
        .read(true)
        .write(true)
        .open(path)
        .map_err(&io)?;
    let size = file.metadata().map_err(&io)?.len();
    let mut found = scan(&file, size)?;
    if found.finished {
        return Ok(None);
    }
    let at = At(&file);
    // The last chunk: decompressed and checked (its CRC, by the reader), its message indexes
    // compared with what it holds. A chunk that does not read is dropped with what follows.
    let mut rebuilt_indexes = Vec::new();
    let mut cut = found.data_end;
    while let Some(last) = found.index.chunks.last().cloned() {
        match at.chunk_contents(&last.index) {
            Ok(contents) => {
                // Its message indexes, where it has messages, must be there and count them all
                // (a chunk's counts come from its indexes when it has them).
                let indexed = !last.index.message_index_offsets.is_empty();
                let rebuild =
                    !contents.counts.is_empty() && (!indexed || contents.counts != last.counts);
                if rebuild {
                    cut = last.index.chunk_start_offset + last.index.chunk_length;
                    let entry = found.index.chunks.last_mut().expect("the last chunk");
                    entry.index.message_index_offsets.clear();
                    entry.index.message_index_length = 0;
                    let mut at_offset = cut;
                    for (channel_id, records) in contents.entries {
                        let start = rebuilt_indexes.len();
                        encode_record(
                            &mut rebuilt_indexes,
                            &Record::MessageIndex(mcap::records::MessageIndex {
                                channel_id,
                                records,
                            }),
                        )?;
                        let len = (rebuilt_indexes.len() - start) as u64;
                        entry
                            .index
                            .message_index_offsets
                            .insert(channel_id, at_offset);
                        entry.index.message_index_length += len;
                        at_offset += len;
                    }
                    entry.counts = contents.counts;
                    // Whatever followed the chunk's indexes is cut with them.
                    found.index.metadata.retain(|m| m.offset < cut);
                    found.index.attachments.retain(|a| a.offset < cut);
                }
                break;
            }
            Err(e) => {
                tracing::warn!(path = %path.display(), error = %e, "a cut-off chunk dropped");
                cut = last.index.chunk_start_offset;
                found.index.chunks.pop();
                found.index.metadata.retain(|m| m.offset < cut);
                found.index.attachments.retain(|a| a.offset < cut);
            }
        }
    }
    let data_end = cut + rebuilt_indexes.len() as u64;
    let tail = summary_tail(data_end, &found.index)?;
    file.set_len(cut).map_err(&io)?;
    file.write_all_at(&rebuilt_indexes, cut).map_err(&io)?;
    file.write_all_at(&tail, data_end).map_err(&io)?;
    file.sync_all().map_err(&io)?;
    let size_bytes = data_end + tail.len() as u64;
    Ok(Some((
        Repaired {
            cut_bytes: size.saturating_sub(cut),
            size_bytes,
        },
        found.index,
    )))
}

/// Rewrite the file at `path` with each metadata record passed through `edit` (which says
/// whether it changed it), when any changes: every other record copied byte for byte into a
/// temporary file in the same directory, a new summary written for it, the file synced and
/// renamed over the original (and the directory synced), so that a crash at any point leaves
/// either the old file or the new one whole. The file must be finished ([`repair`] first).
/// Returns whether it was rewritten.
pub fn rewrite_metadata(
    path: &Path,
    mut edit: impl FnMut(&mut Metadata) -> bool,
) -> Result<bool, McapFileError> {
    let io = io_error(path);
    let mut file = File::open(path).map_err(&io)?;
    // First only the summary and the metadata records it indexes: most files need nothing.
    let Some(summary) = read_summary(&mut file) else {
        return Err(McapFileError::Unfinished);
    };
    let at = At(&file);
    let mut edited = BTreeMap::new();
    for m in &summary.metadata_indexes {
        let body = at
            .bytes(
                m.offset + RECORD_PREFIX,
                (m.length - RECORD_PREFIX) as usize,
            )
            .map_err(&io)?;
        let Record::Metadata(mut metadata) = mcap::parse_record(op::METADATA, &body)? else {
            return Err(bad(format!("no metadata at {}", m.offset)));
        };
        if edit(&mut metadata) {
            edited.insert(m.offset, metadata);
        }
    }
    if edited.is_empty() {
        return Ok(false);
    }
    let size = file.metadata().map_err(&io)?.len();
    let found = scan(&file, size)?;
    if !found.finished || found.index.metadata.len() != summary.metadata_indexes.len() {
        return Err(bad(
            "the summary does not index the file's metadata as a scan finds it",
        ));
    }
    let tmp = temp_path(path);
    let result = write_rewritten(&at, &found, &edited, &tmp);
    if let Err(e) = result {
        let _ = std::fs::remove_file(&tmp);
        return Err(e);
    }
    std::fs::rename(&tmp, path).map_err(&io)?;
    if let Some(dir) = path.parent() {
        File::open(dir)
            .and_then(|d| d.sync_all())
            .map_err(io_error(dir))?;
    }
    Ok(true)
}

/// The temporary file [`rewrite_metadata`] writes beside `path` (a crash can leave one: the
/// original is then whole, and the temporary file is deleted at the next start).
pub fn temp_path(path: &Path) -> PathBuf {
    let mut name = path.file_name().unwrap_or_default().to_os_string();
    name.push(".rewriting");
    path.with_file_name(name)
}

fn write_rewritten(
    at: &At<'_>,
    found: &Scan,
    edited: &BTreeMap<u64, Metadata>,
    tmp: &Path,
) -> Result<(), McapFileError> {
    let io = io_error(tmp);
    let out = File::create(tmp).map_err(&io)?;
    let mut w = std::io::BufWriter::with_capacity(1 << 16, out);
    w.write_all(mcap::MAGIC).map_err(&io)?;
    let mut pos = mcap::MAGIC.len() as u64;
    // Old offset -> new offset of every record copied, to move the indexes with them.
    let mut moved = BTreeMap::new();
    let mut metadata = Vec::new();
    let mut buf = vec![0u8; 1 << 16];
    for r in &found.records {
        moved.insert(r.offset, pos);
        if let Some(m) = edited.get(&r.offset) {
            let mut encoded = Vec::new();
            encode_record(&mut encoded, &Record::Metadata(m.clone()))?;
            w.write_all(&encoded).map_err(&io)?;
            metadata.push(MetadataIndex {
                offset: pos,
                length: encoded.len() as u64,
                name: m.name.clone(),
            });
            pos += encoded.len() as u64;
            continue;
        }
        if r.opcode == op::METADATA {
            let old = found
                .index
                .metadata
                .iter()
                .find(|m| m.offset == r.offset)
                .ok_or_else(|| bad("a metadata record without its index"))?;
            metadata.push(MetadataIndex {
                offset: pos,
                length: old.length,
                name: old.name.clone(),
            });
        }
        // Copy the record as it is, in pieces.
        let mut left = r.len;
        let mut from = r.offset;
        while left > 0 {
            let n = left.min(buf.len() as u64) as usize;
            at.0.read_exact_at(&mut buf[..n], from)
                .map_err(McapFileError::from_io)?;
            w.write_all(&buf[..n]).map_err(&io)?;
            left -= n as u64;
            from += n as u64;
        }
        pos += r.len;
    }
    let new = |old: u64| {
        moved
            .get(&old)
            .copied()
            .ok_or_else(|| bad(format!("an index points at {old}, where no record starts")))
    };
    let mut index = found.index.clone();
    for c in &mut index.chunks {
        c.index.chunk_start_offset = new(c.index.chunk_start_offset)?;
        for offset in c.index.message_index_offsets.values_mut() {
            *offset = new(*offset)?;
        }
    }
    for a in &mut index.attachments {
        a.offset = new(a.offset)?;
    }
    index.metadata = metadata;
    let tail = summary_tail(pos, &index)?;
    w.write_all(&tail).map_err(&io)?;
    let out = w.into_inner().map_err(|e| io(e.into_error()))?;
    out.sync_all().map_err(&io)?;
    Ok(())
}

/// Reads a run's messages chunk by chunk through its index.
pub struct RunReader {
    file: File,
    pub index: RunIndex,
    /// Where the scanned data section ends (a live run's flushed length); 0 for a finished
    /// file read by its summary.
    pub data_end: u64,
    /// Read as a run still recording: what the writer had flushed when it was opened.
    pub live: bool,
}

impl RunReader {
    /// Open `path`: a finished file by its summary; a file still growing (`flushed` = the
    /// length the writer has flushed whole) or one without a summary by a scan.
    pub fn open(path: &Path, flushed: Option<u64>) -> Result<RunReader, McapFileError> {
        let io = io_error(path);
        let mut file = File::open(path).map_err(&io)?;
        if flushed.is_none() {
            if let Some(index) = RunIndex::from_summary(&mut file) {
                return Ok(RunReader {
                    file,
                    index,
                    data_end: 0,
                    live: false,
                });
            }
        }
        let limit = match flushed {
            Some(n) => n,
            None => file.metadata().map_err(&io)?.len(),
        };
        let found = scan(&file, limit)?;
        Ok(RunReader {
            file,
            index: found.index,
            data_end: found.data_end,
            live: flushed.is_some(),
        })
    }

    /// The chunks (their positions in [`RunIndex::chunks`]) that hold messages on any of
    /// `channels`, in file order.
    pub fn chunks_with(&self, channels: &[u16]) -> Vec<usize> {
        (0..self.index.chunks.len())
            .filter(|&k| {
                let c = &self.index.chunks[k].counts;
                channels.iter().any(|id| c.get(id).is_some_and(|&n| n > 0))
            })
            .collect()
    }

    /// Every message of chunk `k` in file order: `f(channel_id, log_time_ns, data)`, false
    /// stops. Reads and decompresses that chunk only.
    pub fn each_message(
        &self,
        k: usize,
        mut f: impl FnMut(u16, u64, &[u8]) -> bool,
    ) -> Result<(), McapFileError> {
        let chunk = &self
            .index
            .chunks
            .get(k)
            .ok_or_else(|| bad(format!("no chunk {k}")))?
            .index;
        At(&self.file).each_record_in_chunk(chunk, |_, record| {
            Ok(match record {
                Record::Message { header, data } => f(header.channel_id, header.log_time, &data),
                _ => true,
            })
        })
    }

    /// The `n`th message (from 0, in file order) on `channel`: seeks through the chunks' counts
    /// and reads one chunk. `Err(total)` when there are not that many.
    pub fn nth(&self, channel: u16, n: u64) -> Result<Result<Vec<u8>, u64>, McapFileError> {
        let mut before = 0u64;
        for (k, chunk) in self.index.chunks.iter().enumerate() {
            let here = chunk.counts.get(&channel).copied().unwrap_or(0);
            if n < before + here {
                let mut seen = before;
                let mut found = None;
                self.each_message(k, |id, _, data| {
                    if id != channel {
                        return true;
                    }
                    if seen == n {
                        found = Some(data.to_vec());
                        return false;
                    }
                    seen += 1;
                    true
                })?;
                return found
                    .map(Ok)
                    .ok_or_else(|| bad(format!("chunk {k} holds fewer messages than indexed")));
            }
            before += here;
        }
        Ok(Err(before))
    }

    /// The bytes `[offset, offset + buf.len())` of the file.
    pub fn read_at(&self, buf: &mut [u8], offset: u64) -> std::io::Result<()> {
        self.file.read_exact_at(buf, offset)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::recording::mcap_file::{self, RunFile, CAMERA, TICK};

    fn write_run(path: &Path, ticks: u64, flush_every: u64) -> RunFile {
        let meta = BTreeMap::from([("config".to_string(), "{}".to_string())]);
        let mut f = RunFile::create(path, meta).unwrap();
        for k in 0..ticks {
            f.write(TICK, 1000 + k, format!("{{\"tick\": {k}}}").as_bytes())
                .unwrap();
            if k % 3 == 0 {
                f.write_jpeg(1000 + k, &[0xff, 0xd8, k as u8]).unwrap();
            }
            if (k + 1) % flush_every == 0 {
                f.flush().unwrap();
            }
        }
        f
    }

    fn all_messages(buf: &[u8]) -> Vec<(String, u64, Vec<u8>)> {
        let mut out = Vec::new();
        assert!(mcap_file::for_each_message(buf, |m| {
            out.push((m.channel.topic.clone(), m.log_time, m.data.to_vec()));
            true
        }));
        out
    }

    #[test]
    fn the_index_of_a_finished_file_matches_its_scan_and_finds_the_nth_frame() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("1.mcap");
        write_run(&path, 100, 10).finish().unwrap();
        let mut file = File::open(&path).unwrap();
        let from_summary = RunIndex::from_summary(&mut file).unwrap();
        let size = file.metadata().unwrap().len();
        let scanned = scan(&file, size).unwrap();
        assert!(scanned.finished);
        let camera = from_summary.channel_id(CAMERA).unwrap();
        assert_eq!(from_summary.count(camera), 34);
        assert_eq!(scanned.index.count(camera), 34);
        assert_eq!(
            from_summary.chunks.len(),
            scanned.index.chunks.len(),
            "{from_summary:?}"
        );
        let reader = RunReader::open(&path, None).unwrap();
        let frame = reader.nth(camera, 20).unwrap().unwrap();
        assert_eq!(mcap_file::jpeg_of(&frame).unwrap(), vec![0xff, 0xd8, 60]);
        assert_eq!(reader.nth(camera, 34).unwrap(), Err(34));
    }

    #[test]
    fn a_live_prefix_with_its_summary_tail_is_a_whole_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("1.mcap");
        let mut f = write_run(&path, 95, 10);
        // 90 ticks flushed, 5 more in the open chunk.
        let flushed = f.durable_bytes();
        let file = File::open(&path).unwrap();
        let found = scan(&file, flushed).unwrap();
        assert_eq!(found.data_end, flushed);
        let mut snapshot = std::fs::read(&path).unwrap()[..flushed as usize].to_vec();
        snapshot.extend(summary_tail(flushed, &found.index).unwrap());
        let summary = mcap::Summary::read(&snapshot).unwrap().expect("a summary");
        assert_eq!(
            summary
                .stats
                .as_ref()
                .unwrap()
                .channel_message_counts
                .values()
                .sum::<u64>(),
            120
        );
        let ticks = all_messages(&snapshot)
            .iter()
            .filter(|m| m.0 == TICK)
            .count();
        assert_eq!(ticks, 90);
        // The indexed reader of the crate reads it too, through the chunk indexes.
        let mut read = 0;
        for chunk in &summary.chunk_indexes {
            read += summary.stream_chunk(&snapshot, chunk).unwrap().count();
        }
        assert_eq!(read, 120);
        f.write(TICK, 5000, b"{\"tick\": 999}").unwrap();
        f.finish().unwrap();
    }

    #[test]
    fn a_cut_off_file_is_repaired_in_place_and_a_second_repair_does_nothing() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("1.mcap");
        let f = write_run(&path, 95, 10);
        // Killed: the open chunk's placeholder is on disk, never finished.
        std::mem::forget(f);
        let (repaired, index) = repair(&path).unwrap().expect("repaired");
        assert!(repaired.cut_bytes > 0, "{repaired:?}");
        assert_eq!(index.count(index.channel_id(TICK).unwrap()), 90);
        let buf = std::fs::read(&path).unwrap();
        assert_eq!(buf.len() as u64, repaired.size_bytes);
        assert!(mcap::Summary::read(&buf).unwrap().is_some());
        assert_eq!(
            all_messages(&buf).iter().filter(|m| m.0 == TICK).count(),
            90
        );
        assert!(repair(&path).unwrap().is_none());
    }

    #[test]
    fn zeros_a_crash_left_after_the_last_chunk_are_cut() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("1.mcap");
        write_run(&path, 20, 10).finish().unwrap();
        let file = File::open(&path).unwrap();
        let data_end = scan(&file, file.metadata().unwrap().len())
            .unwrap()
            .data_end;
        drop(file);
        let f = std::fs::OpenOptions::new().write(true).open(&path).unwrap();
        f.set_len(data_end).unwrap();
        f.set_len(data_end + 4096).unwrap();
        let (repaired, index) = repair(&path).unwrap().unwrap();
        assert_eq!(repaired.cut_bytes, 4096);
        assert_eq!(index.count(index.channel_id(TICK).unwrap()), 20);
        let buf = std::fs::read(&path).unwrap();
        assert_eq!(
            all_messages(&buf).iter().filter(|m| m.0 == TICK).count(),
            20
        );
    }

    #[test]
    fn a_chunk_whose_message_indexes_were_not_written_gets_them_rebuilt() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("1.mcap");
        write_run(&path, 30, 10).finish().unwrap();
        // Cut the file right after its last chunk, before that chunk's message indexes.
        let file = File::open(&path).unwrap();
        let found = scan(&file, file.metadata().unwrap().len()).unwrap();
        let last = found.index.chunks.last().unwrap().index.clone();
        drop(file);
        let cut = last.chunk_start_offset + last.chunk_length;
        std::fs::OpenOptions::new()
            .write(true)
            .open(&path)
            .unwrap()
            .set_len(cut)
            .unwrap();
        let (_, index) = repair(&path).unwrap().unwrap();
        assert_eq!(index.count(index.channel_id(TICK).unwrap()), 30);
        let buf = std::fs::read(&path).unwrap();
        let summary = mcap::Summary::read(&buf).unwrap().unwrap();
        let last = summary.chunk_indexes.last().unwrap();
        let indexes = summary.read_message_indexes(&buf, last).unwrap();
        assert_eq!(indexes.values().map(Vec::len).sum::<usize>(), 10 + 3);
        assert_eq!(all_messages(&buf).len(), 30 + 10);
    }

    #[test]
    fn metadata_is_rewritten_with_every_chunk_kept() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("1.mcap");
        write_run(&path, 50, 10).finish().unwrap();
        let before = all_messages(&std::fs::read(&path).unwrap());
        assert!(!rewrite_metadata(&path, |_| false).unwrap());
        assert!(rewrite_metadata(&path, |m| {
            m.metadata.insert("config".into(), "{\"a\": 1}".into());
            true
        })
        .unwrap());
        let buf = std::fs::read(&path).unwrap();
        let summary = mcap::Summary::read(&buf).unwrap().unwrap();
        let m = mcap::read::metadata(&buf, &summary.metadata_indexes[0]).unwrap();
        assert_eq!(m.metadata["config"], "{\"a\": 1}");
        assert_eq!(all_messages(&buf), before);
        assert!(!temp_path(&path).exists());
    }
}
