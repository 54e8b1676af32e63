//! Reads an episode file, finished or left behind by a crashed recorder.
//!
//! The file is scanned linearly (the summary is not needed): metadata, then every chunk whole. A chunk is
//! kept only when it is complete and its CRC checks out; the first torn or unreadable record ends the scan
//! and marks the episode `truncated`, as does a missing footer.

use std::collections::{BTreeSet, HashMap};
use std::path::{Path, PathBuf};

use falcon_common::WireMessage;
use mcap::read::{ChunkReader, LinearReader, Options};
use mcap::records::Record;

use crate::meta::{EpisodeMeta, METADATA_NAME};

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

/// One stored message: its key, when it was logged and its exact wire bytes.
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
    let mut topics: HashMap<u16, String> = HashMap::new();
    let mut meta = None;
    let mut messages = Vec::new();
    let mut chunks = 0;
    let mut footer = false;
    let mut stop: Option<String> = None;
    let reader = match LinearReader::new_with_options(bytes, Options::IgnoreEndMagic.into()) {
        Ok(r) => r,
        Err(e) => return Err(RecordError::BadMetadata { path, reason: e.to_string() }),
    };
    for record in reader {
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
                topics.insert(c.id, c.topic);
            }
            Record::Chunk { header, data } => match read_chunk(header, &data, &mut topics) {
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
                if let Some(topic) = topics.get(&header.channel_id) {
                    messages.push(RecordedMessage {
                        topic: topic.clone(),
                        log_time_ns: header.log_time,
                        payload: data.into_owned(),
                    });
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
    Ok(Episode { path, meta, truncated: stop.is_some(), truncation: stop, chunks, messages })
}

/// All messages of one complete chunk, or an error (then none of them are kept).
fn read_chunk(
    header: mcap::records::ChunkHeader,
    data: &[u8],
    topics: &mut HashMap<u16, String>,
) -> Result<Vec<RecordedMessage>, mcap::McapError> {
    let mut out = Vec::new();
    for record in ChunkReader::new(header, data)? {
        match record? {
            Record::Channel(c) => {
                topics.entry(c.id).or_insert(c.topic);
            }
            Record::Message { header, data } => {
                let Some(topic) = topics.get(&header.channel_id) else { continue };
                out.push(RecordedMessage {
                    topic: topic.clone(),
                    log_time_ns: header.log_time,
                    payload: data.into_owned(),
                });
            }
            _ => {}
        }
    }
    Ok(out)
}
