//! Writes one episode as a chunk-compressed MCAP file.
//!
//! Crash tolerance: chunks are built in memory (`disable_seeking`, so nothing of an open chunk is on disk)
//! and closed after [`CHUNK_MAX_BYTES`] of payload or [`CHUNK_MAX_NS`] of log time, whichever comes first;
//! each closed chunk is written and the file flushed at once. A writer killed at any moment therefore leaves
//! the header, the episode metadata and every completed chunk, and at most one torn record after them.

use std::collections::HashMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use anyhow::Context;
use falcon_common::codec::MessageKind;
use falcon_common::ros2;
use mcap::records::{MessageHeader, Metadata};
use mcap::{WriteOptions, Writer};

use crate::meta::{EpisodeMeta, METADATA_NAME};

/// Message encoding of every channel this writer adds: ROS 2 CDR, each channel with its `ros2msg` schema.
pub const MESSAGE_ENCODING: &str = falcon_common::ros2::MESSAGE_ENCODING;
/// Message encoding of recordings made before the ROS 2 schemas: the FALCON codec's bytes, header included.
/// [`EpisodeReader`](crate::EpisodeReader) still reads them.
pub const LEGACY_MESSAGE_ENCODING: &str = "falcon-bincode";
/// Channel metadata naming the Zenoh key a channel was recorded from (its MCAP topic is the ROS name).
pub const KEY_METADATA: &str = "falcon.key";
/// Channel metadata naming the message kind (its wire byte).
pub const KIND_METADATA: &str = "falcon.kind";
/// A chunk is closed once its payload reaches this many bytes...
pub const CHUNK_MAX_BYTES: usize = 1 << 20;
/// ... or once it spans this much log time.
pub const CHUNK_MAX_NS: u64 = 1_000_000_000;
/// Per-message overhead of a Message record inside a chunk (opcode, length, header).
const MESSAGE_OVERHEAD: usize = 1 + 8 + 2 + 4 + 8 + 8;

/// The ROS 2 topic name a Zenoh key is recorded under: a leading slash, and characters ROS names do not allow
/// (`-`, `.`, ...) as `_`. The key itself is kept in the channel's [`KEY_METADATA`].
pub fn ros_topic(key: &str) -> String {
    let name: String = key.chars().map(|c| if c.is_ascii_alphanumeric() || c == '/' { c } else { '_' }).collect();
    format!("/{}", name.trim_start_matches('/'))
}

/// What a finished file holds.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct WriteStats {
    pub path: PathBuf,
    pub messages: u64,
    pub payload_bytes: u64,
    pub chunks: u64,
    pub file_bytes: u64,
}

/// An episode file being written. Call [`finish`](Self::finish) to add the summary and footer.
pub struct EpisodeWriter {
    path: PathBuf,
    mcap: Writer<BufWriter<File>>,
    schemas: HashMap<u8, u16>,
    channels: HashMap<String, (u16, MessageKind)>,
    sequences: HashMap<u16, u32>,
    /// Payload bytes and first log time of the open chunk (None: no chunk open).
    chunk_bytes: usize,
    chunk_start_ns: Option<u64>,
    messages: u64,
    payload_bytes: u64,
    chunks: u64,
}

impl EpisodeWriter {
    /// Creates (truncates) `path` and writes the header and the episode metadata, flushed to the OS.
    pub fn create(path: impl AsRef<Path>, meta: &EpisodeMeta) -> anyhow::Result<Self> {
        let path = path.as_ref().to_path_buf();
        let file = File::create(&path).with_context(|| format!("creating {}", path.display()))?;
        let options = WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            // rosbag2 opens MCAP files of the `ros2` profile: CDR messages with `ros2msg` schemas.
            .profile("ros2")
            .library(format!("falcon-record {}", env!("CARGO_PKG_VERSION")))
            // We close chunks ourselves (size or log time) so that each closed chunk is flushed.
            .chunk_size(None)
            // Buffer the open chunk in memory: nothing half-built ever reaches the file.
            .disable_seeking(true)
            .compression_threads(0);
        let mut mcap = Writer::with_options(BufWriter::with_capacity(256 << 10, file), options)
            .with_context(|| format!("starting MCAP file {}", path.display()))?;
        mcap.write_metadata(&Metadata { name: METADATA_NAME.to_string(), metadata: meta.to_map() })
            .with_context(|| format!("writing episode metadata to {}", path.display()))?;
        mcap.flush().with_context(|| format!("flushing {}", path.display()))?;
        Ok(Self {
            path,
            mcap,
            schemas: HashMap::new(),
            channels: HashMap::new(),
            sequences: HashMap::new(),
            chunk_bytes: 0,
            chunk_start_ns: None,
            messages: 0,
            payload_bytes: 0,
            chunks: 0,
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    pub fn messages(&self) -> u64 {
        self.messages
    }

    /// Stores one message given as its wire bytes (the codec's, already validated) on the channel of `topic`,
    /// as ROS 2 CDR.
    pub fn write(&mut self, topic: &str, kind: MessageKind, log_time_ns: u64, payload: &[u8]) -> anyhow::Result<()> {
        let (cdr, own_sequence) = ros2::wire_to_cdr(kind, payload).with_context(|| format!("a message on {topic}"))?;
        let payload = cdr.as_slice();
        let channel_id = self.channel(topic, kind)?;
        let counter = self.sequences.entry(channel_id).or_insert(0);
        *counter = counter.wrapping_add(1);
        // A camera frame's own `seq` has no field in sensor_msgs/Image: the MCAP sequence keeps it.
        let sequence = own_sequence.map(|s| s as u32).unwrap_or(*counter);
        let header = MessageHeader { channel_id, sequence, log_time: log_time_ns, publish_time: log_time_ns };
        self.mcap
            .write_to_known_channel(&header, payload)
            .with_context(|| format!("writing a message on {topic} to {}", self.path.display()))?;
        self.messages += 1;
        self.payload_bytes += payload.len() as u64;
        self.chunk_bytes += payload.len() + MESSAGE_OVERHEAD;
        let start = *self.chunk_start_ns.get_or_insert(log_time_ns);
        if self.chunk_bytes >= CHUNK_MAX_BYTES || log_time_ns.saturating_sub(start) >= CHUNK_MAX_NS {
            self.flush()?;
        }
        Ok(())
    }

    /// Closes the open chunk when its first message is [`CHUNK_MAX_NS`] older than `now_ns`, so a quiet
    /// stream still reaches the disk. Call it periodically with the clock that stamps `log_time_ns`.
    pub fn flush_if_older(&mut self, now_ns: u64) -> anyhow::Result<()> {
        match self.chunk_start_ns {
            Some(start) if now_ns.saturating_sub(start) >= CHUNK_MAX_NS => self.flush(),
            _ => Ok(()),
        }
    }

    /// Closes the open chunk (if any), writes it and flushes the file to the OS.
    pub fn flush(&mut self) -> anyhow::Result<()> {
        let had_chunk = self.chunk_start_ns.take().is_some();
        self.chunk_bytes = 0;
        self.mcap.flush().with_context(|| format!("flushing a chunk to {}", self.path.display()))?;
        if had_chunk {
            self.chunks += 1;
        }
        Ok(())
    }

    /// Writes the last chunk, the summary and the footer, and syncs the file to disk.
    pub fn finish(mut self) -> anyhow::Result<WriteStats> {
        if self.chunk_start_ns.take().is_some() {
            self.chunks += 1;
        }
        self.mcap.finish().with_context(|| format!("finishing {}", self.path.display()))?;
        let file = self
            .mcap
            .into_inner()
            .into_inner()
            .map_err(|e| anyhow::anyhow!("flushing {}: {}", self.path.display(), e.error()))?;
        file.sync_all().with_context(|| format!("syncing {}", self.path.display()))?;
        let file_bytes = file.metadata().map(|m| m.len()).unwrap_or(0);
        Ok(WriteStats {
            path: self.path,
            messages: self.messages,
            payload_bytes: self.payload_bytes,
            chunks: self.chunks,
            file_bytes,
        })
    }

    fn channel(&mut self, topic: &str, kind: MessageKind) -> anyhow::Result<u16> {
        if let Some(&(id, known)) = self.channels.get(topic) {
            anyhow::ensure!(known == kind, "{topic} carries {known:?}, not {kind:?}");
            return Ok(id);
        }
        let schema_id = match self.schemas.get(&(kind as u8)) {
            Some(&id) => id,
            None => {
                let schema = ros2::schema(kind);
                let id = self.mcap.add_schema(ros2::ros_type(kind), ros2::SCHEMA_ENCODING, schema.as_bytes())?;
                self.schemas.insert(kind as u8, id);
                id
            }
        };
        let metadata =
            [(KIND_METADATA.to_string(), (kind as u8).to_string()), (KEY_METADATA.to_string(), topic.to_string())]
                .into();
        let id = self
            .mcap
            .add_channel(schema_id, &ros_topic(topic), MESSAGE_ENCODING, &metadata)
            .with_context(|| format!("adding channel {topic} to {}", self.path.display()))?;
        self.channels.insert(topic.to_string(), (id, kind));
        Ok(id)
    }
}

impl std::fmt::Debug for EpisodeWriter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("EpisodeWriter").field("path", &self.path).field("messages", &self.messages).finish()
    }
}
