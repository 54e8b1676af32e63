//! Reads an episode file, finished or left behind by a crashed recorder.
//!
//! The file is scanned linearly (the summary is not needed): metadata, then every chunk whole. A chunk is
//! kept only when it is complete and its CRC checks out; the first torn or unreadable record ends the scan
//! and marks the episode `truncated`, as does a missing footer.

use std::collections::{BTreeSet, HashMap};
use std::path::{Path, PathBuf};

use falcon_common::codec::MessageKind;
use falcon_common::msg::CameraFrame;
use falcon_common::{ros2, WireMessage};
use mcap::records::{op, Record};
use mcap::sans_io::{LinearReadEvent, LinearReader as SansIoReader, LinearReaderOptions};

use crate::meta::{EpisodeMeta, METADATA_NAME};
use crate::writer::{CHUNK_MAX_BYTES, KEY_METADATA, KIND_METADATA, LEGACY_MESSAGE_ENCODING, MESSAGE_ENCODING};

/// Why a file cannot be read as an episode. Every variant names the file.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    #[error("{}: {source}", path.display())]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{}: empty file, not an episode recording", path.display())]
    Empty { path: PathBuf },
    #[error("{}: not an MCAP file (bad magic bytes)", path.display())]
    NotMcap { path: PathBuf },
    #[error("{}: no `{METADATA_NAME}` metadata record: not a FALCON episode, or cut before its metadata", path.display())]
    NoMetadata { path: PathBuf },
    #[error("{}: bad `{METADATA_NAME}` metadata: {reason}", path.display())]
    BadMetadata { path: PathBuf, reason: String },
}

/// One stored message: its key, when it was logged and its wire bytes (the codec's, as it crossed Zenoh; a
/// CDR channel's message is converted back to them).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RecordedMessage {
    pub topic: String,
    pub log_time_ns: u64,
    pub payload: Vec<u8>,
}

/// A read episode.
#[derive(Debug, Clone)]
pub struct Episode {
    pub path: PathBuf,
    pub meta: EpisodeMeta,
    /// The file has no footer or ends in a torn record: a crashed writer. `messages` holds the complete chunks.
    pub truncated: bool,
    /// Why the scan stopped early, when it did.
    pub truncation: Option<String>,
    /// Complete chunks read.
    pub chunks: usize,
    /// Every message, sorted by log time (stable: equal times keep file order).
    pub messages: Vec<RecordedMessage>,
    /// Messages in complete chunks that did not decode against their channel's schema (counted and left out),
    /// with the first reason.
    pub undecodable: usize,
    pub undecodable_reason: Option<String>,
}

impl Episode {
    /// Every topic with at least one message, sorted.
    pub fn topics(&self) -> Vec<String> {
        let set: BTreeSet<&str> = self.messages.iter().map(|m| m.topic.as_str()).collect();
        set.into_iter().map(str::to_string).collect()
    }

    /// Messages on `topic`, in log time order.
    pub fn messages_on<'a>(&'a self, topic: &'a str) -> impl Iterator<Item = &'a RecordedMessage> + 'a {
        self.messages.iter().filter(move |m| m.topic == topic)
    }

    /// Decoded messages on `topic` with their log times; undecodable payloads are skipped (and logged).
    pub fn decode<T: WireMessage>(&self, topic: &str) -> Vec<(u64, T)> {
        let (decoded, skipped) = self.decode_counted(topic);
        if skipped > 0 {
            tracing::warn!(topic, skipped, file = %self.path.display(), "skipped undecodable payloads");
        }
        decoded
    }

    /// Like [`decode`](Self::decode), also returning how many payloads did not decode as `T`.
    pub fn decode_counted<T: WireMessage>(&self, topic: &str) -> (Vec<(u64, T)>, usize) {
        let mut skipped = 0;
        let decoded = self
            .messages_on(topic)
            .filter_map(|m| match falcon_common::codec::decode::<T>(&m.payload) {
                Ok(v) => Some((m.log_time_ns, v)),
                Err(_) => {
                    skipped += 1;
                    None
                }
            })
            .collect();
        (decoded, skipped)
    }
}

/// Opens episode files.
pub struct EpisodeReader;

impl EpisodeReader {
    /// Reads the whole file (finished or truncated) into an [`Episode`].
    pub fn open(path: impl AsRef<Path>) -> Result<Episode, RecordError> {
        let path = path.as_ref().to_path_buf();
        let bytes = std::fs::read(&path).map_err(|source| RecordError::Io { path: path.clone(), source })?;
        read_bytes(path, &bytes)
    }
}

fn read_bytes(path: PathBuf, bytes: &[u8]) -> Result<Episode, RecordError> {
    if bytes.is_empty() {
        return Err(RecordError::Empty { path });
    }
    if !bytes.starts_with(mcap::MAGIC) {
        return Err(RecordError::NotMcap { path });
    }
    let mut channels: HashMap<u16, ChannelInfo> = HashMap::new();
    let mut meta = None;
    let mut messages = Vec::new();
    let mut undecodable = Undecodable::default();
    let mut chunks = 0;
    let mut footer = false;
    let mut stop: Option<String> = None;
    // The file's own length bounds every top-level record; chunks are opened by `read_chunk`.
    let options = LinearReaderOptions::default()
        .with_skip_end_magic(true)
        .with_emit_chunks(true)
        .with_record_length_limit(bytes.len());
    for record in CheckedRecords::new(options, bytes) {
        let record = match record {
            Ok(r) => r,
            Err(e) => {
                stop = Some(format!("torn or unreadable record: {e}"));
                break;
            }
        };
        match record {
            Record::Metadata(m) if m.name == METADATA_NAME => {
                let parsed = EpisodeMeta::from_map(&m.metadata)
                    .map_err(|reason| RecordError::BadMetadata { path: path.clone(), reason })?;
                meta.get_or_insert(parsed);
            }
            Record::Channel(c) => {
                channels.insert(c.id, ChannelInfo::of(&c));
            }
            Record::Chunk { header, data } => match read_chunk(header, &data, &mut channels, &mut undecodable) {
                Ok(mut chunk) => {
                    chunks += 1;
                    messages.append(&mut chunk);
                }
                Err(e) => {
                    stop = Some(format!("damaged chunk: {e}"));
                    break;
                }
            },
            Record::Message { header, data } => {
                if let Some(channel) = channels.get(&header.channel_id) {
                    messages.extend(undecodable.keep(channel.message(&header, &data)));
                }
            }
            Record::Footer(_) => footer = true,
            _ => {}
        }
    }
    let meta = meta.ok_or_else(|| RecordError::NoMetadata { path: path.clone() })?;
    if stop.is_none() && !footer {
        stop = Some("no footer (the writer did not finish)".to_string());
    }
    if stop.is_none() && !bytes.ends_with(mcap::MAGIC) {
        stop = Some("footer without the closing magic bytes".to_string());
    }
    messages.sort_by_key(|m| m.log_time_ns);
    if undecodable.count > 0 {
        let reason = undecodable.first.as_deref().unwrap_or_default();
        tracing::warn!(file = %path.display(), count = undecodable.count, reason, "left out undecodable messages");
    }
    Ok(Episode {
        path,
        meta,
        truncated: stop.is_some(),
        truncation: stop,
        chunks,
        messages,
        undecodable: undecodable.count,
        undecodable_reason: undecodable.first,
    })
}

/// What a channel record says about its messages.
struct ChannelInfo {
    /// The Zenoh key (`falcon.key` metadata; the topic itself in recordings made before it).
    key: String,
    /// `Some(kind)`: CDR to be converted back to wire bytes; `None`: already wire bytes (the old encoding).
    cdr_kind: Option<Result<MessageKind, String>>,
}

impl ChannelInfo {
    fn of(c: &mcap::records::Channel) -> Self {
        let key = c.metadata.get(KEY_METADATA).cloned().unwrap_or_else(|| c.topic.clone());
        let cdr_kind = (c.message_encoding != LEGACY_MESSAGE_ENCODING).then(|| {
            if c.message_encoding != MESSAGE_ENCODING {
                return Err(format!("{}: message encoding `{}` is not CDR", c.topic, c.message_encoding));
            }
            let byte = c.metadata.get(KIND_METADATA).and_then(|b| b.parse::<u8>().ok());
            byte.and_then(MessageKind::from_byte)
                .ok_or_else(|| format!("{}: no FALCON message kind in its `{KIND_METADATA}` metadata", c.topic))
        });
        Self { key, cdr_kind }
    }

    fn message(&self, header: &mcap::records::MessageHeader, data: &[u8]) -> Result<RecordedMessage, String> {
        let payload = match &self.cdr_kind {
            None => data.to_vec(),
            Some(Ok(kind)) => {
                ros2::cdr_to_wire(*kind, data, header.sequence as u64).map_err(|e| format!("{}: {e}", self.key))?
            }
            Some(Err(why)) => return Err(why.clone()),
        };
        Ok(RecordedMessage { topic: self.key.clone(), log_time_ns: header.log_time, payload })
    }
}

/// Messages left out because they did not decode, and the first reason.
#[derive(Default)]
struct Undecodable {
    count: usize,
    first: Option<String>,
}

impl Undecodable {
    fn keep(&mut self, message: Result<RecordedMessage, String>) -> Option<RecordedMessage> {
        message
            .map_err(|why| {
                self.count += 1;
                self.first.get_or_insert(why);
            })
            .ok()
    }
}

/// Largest chunk our writer produces: it closes a chunk once it holds [`CHUNK_MAX_BYTES`], so one more message
/// (at most a full camera frame) can overshoot. Bounds a chunk's uncompressed size and every record inside it.
const MAX_CHUNK_UNCOMPRESSED: usize = 2 * CHUNK_MAX_BYTES + <CameraFrame as WireMessage>::MAX_BYTES;

/// The records of one chunk, read with a length limit. mcap's own `ChunkReader` has none: it reserves whatever
/// a corrupt chunk header or record length claims (found by record/tests/fuzz_reader.rs: one flipped bit asked
/// for 8 EB and aborted the process), so the chunk is replayed through the sans-io reader with a limit.
fn chunk_records(header: &mcap::records::ChunkHeader, data: &[u8]) -> Result<Vec<Record<'static>>, String> {
    if header.uncompressed_size > MAX_CHUNK_UNCOMPRESSED as u64 {
        let size = header.uncompressed_size;
        return Err(format!("chunk claims {size} uncompressed bytes, limit {MAX_CHUNK_UNCOMPRESSED}"));
    }
    let record = chunk_record_bytes(header, data);
    let options = LinearReaderOptions::default()
        .with_skip_start_magic(true)
        .with_skip_end_magic(true)
        .with_validate_chunk_crcs(true)
        .with_record_length_limit(MAX_CHUNK_UNCOMPRESSED);
    CheckedRecords::new(options, &record).collect()
}

/// Records from mcap's sans-io reader, each checked before mcap parses it: mcap (through binrw) reserves a
/// string's claimed u32 length before reading it, so a corrupt length would reserve up to 4 GiB. Records this
/// reader does not use are skipped unparsed; the others have every length prefix checked against their body.
struct CheckedRecords<'a> {
    reader: SansIoReader,
    input: &'a [u8],
}

impl<'a> CheckedRecords<'a> {
    fn new(options: LinearReaderOptions, input: &'a [u8]) -> Self {
        Self { reader: SansIoReader::new_with_options(options), input }
    }
}

impl Iterator for CheckedRecords<'_> {
    type Item = Result<Record<'static>, String>;

    fn next(&mut self) -> Option<Self::Item> {
        while let Some(event) = self.reader.next_event() {
            match event {
                Ok(LinearReadEvent::ReadRequest(need)) => {
                    let n = need.min(self.input.len());
                    self.reader.insert(n).copy_from_slice(&self.input[..n]);
                    self.reader.notify_read(n);
                    self.input = &self.input[n..];
                }
                Ok(LinearReadEvent::Record { data, opcode }) => {
                    if !matches!(opcode, op::CHANNEL | op::MESSAGE | op::CHUNK | op::METADATA | op::FOOTER) {
                        continue;
                    }
                    return Some(match check_record_lengths(opcode, data) {
                        Ok(()) => mcap::parse_record(opcode, data).map(Record::into_owned).map_err(|e| e.to_string()),
                        Err(reason) => Err(format!("record {opcode:#04x}: {reason}")),
                    });
                }
                Err(e) => return Some(Err(e.to_string())),
            }
        }
        None
    }
}

/// Walks the length-prefixed fields of the records we parse; every claimed length must fit in the body.
fn check_record_lengths(opcode: u8, body: &[u8]) -> Result<(), String> {
    let mut c = FieldCursor { body, at: 0 };
    match opcode {
        op::CHANNEL => {
            c.skip(2 + 2)?; // id, schema_id
            c.string("topic")?;
            c.string("message_encoding")?;
            c.string_map("metadata")
        }
        op::METADATA => {
            c.string("name")?;
            c.string_map("metadata")
        }
        op::CHUNK => {
            c.skip(8 + 8 + 8 + 4)?; // start, end, uncompressed_size, uncompressed_crc
            c.string("compression")
        }
        _ => Ok(()), // Message and Footer have fixed fields and a rest-of-body payload.
    }
}

struct FieldCursor<'a> {
    body: &'a [u8],
    at: usize,
}

impl FieldCursor<'_> {
    fn skip(&mut self, n: usize) -> Result<(), String> {
        if n > self.body.len() - self.at {
            return Err(format!("record ends {} bytes early", n - (self.body.len() - self.at)));
        }
        self.at += n;
        Ok(())
    }

    fn u32(&mut self, field: &str) -> Result<usize, String> {
        let at = self.at;
        self.skip(4).map_err(|e| format!("`{field}` length: {e}"))?;
        Ok(u32::from_le_bytes(self.body[at..at + 4].try_into().expect("4 bytes")) as usize)
    }

    fn string(&mut self, field: &str) -> Result<(), String> {
        let len = self.u32(field)?;
        self.skip(len).map_err(|e| format!("`{field}` claims {len} bytes: {e}"))
    }

    /// `map<string, string>`: a u32 byte length, then key/value strings filling exactly that many bytes.
    fn string_map(&mut self, field: &str) -> Result<(), String> {
        let len = self.u32(field)?;
        let end = self.at.checked_add(len).filter(|&e| e <= self.body.len());
        let end = end.ok_or_else(|| format!("`{field}` claims {len} bytes, more than the record holds"))?;
        let mut inner = FieldCursor { body: &self.body[..end], at: self.at };
        while inner.at < end {
            inner.string(field)?;
            inner.string(field)?;
        }
        self.at = end;
        Ok(())
    }
}

/// The chunk record as it is in the file (opcode, length, header fields, compressed records).
fn chunk_record_bytes(header: &mcap::records::ChunkHeader, data: &[u8]) -> Vec<u8> {
    const CHUNK_OPCODE: u8 = 0x06;
    let body_len = 8 + 8 + 8 + 4 + 4 + header.compression.len() + 8 + data.len();
    let mut b = Vec::with_capacity(1 + 8 + body_len);
    b.push(CHUNK_OPCODE);
    b.extend_from_slice(&(body_len as u64).to_le_bytes());
    b.extend_from_slice(&header.message_start_time.to_le_bytes());
    b.extend_from_slice(&header.message_end_time.to_le_bytes());
    b.extend_from_slice(&header.uncompressed_size.to_le_bytes());
    b.extend_from_slice(&header.uncompressed_crc.to_le_bytes());
    b.extend_from_slice(&(header.compression.len() as u32).to_le_bytes());
    b.extend_from_slice(header.compression.as_bytes());
    b.extend_from_slice(&(data.len() as u64).to_le_bytes());
    b.extend_from_slice(data);
    b
}

/// All messages of one complete chunk, or an error (then none of them are kept).
fn read_chunk(
    header: mcap::records::ChunkHeader,
    data: &[u8],
    channels: &mut HashMap<u16, ChannelInfo>,
    undecodable: &mut Undecodable,
) -> Result<Vec<RecordedMessage>, String> {
    let mut out = Vec::new();
    for record in chunk_records(&header, data)? {
        match record {
            Record::Channel(c) => {
                channels.entry(c.id).or_insert_with(|| ChannelInfo::of(&c));
            }
            Record::Message { header, data } => {
                let Some(channel) = channels.get(&header.channel_id) else { continue };
                out.extend(undecodable.keep(channel.message(&header, &data)));
            }
            _ => {}
        }
    }
    Ok(out)
}
