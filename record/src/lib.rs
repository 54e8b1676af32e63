//! Episode recordings: one chunk-compressed MCAP file per episode with every stream of the robot.
//!
//! - [`EpisodeWriter`] stores the exact wire bytes of each message, one MCAP channel per Zenoh key, in
//!   zstd chunks bounded in size and log time; every completed chunk is handed to the OS at once, so a
//!   recorder killed at any moment leaves a file readable up to its last complete chunk.
//! - [`EpisodeReader`] reads finished files and crashed ones (no summary, no footer, a torn last chunk).
//! - [`run_recorder`] follows `EpisodeControl` on the `episode` key and writes one file per episode.

mod meta;
mod reader;
mod recorder;
mod writer;

pub use meta::{EpisodeMeta, METADATA_NAME};
pub use reader::{Episode, EpisodeReader, RecordError, RecordedMessage};
pub use recorder::{episode_file_name, run_recorder, RecorderStats};
pub use writer::{
    schema_encoding, schema_name, EpisodeWriter, WriteStats, CHUNK_MAX_BYTES, CHUNK_MAX_NS, MESSAGE_ENCODING,
};
