//! Episode recordings: one chunk-compressed MCAP file per episode with every stream of the robot.
//!
//! - [`EpisodeWriter`] stores each message as ROS 2 CDR with its `ros2msg` schema (Foxglove and rosbag2 open
//!   the files; see `falcon_common::ros2`), one MCAP channel per Zenoh key, in zstd chunks bounded in size and log time; every completed chunk is handed to the OS at once, so a
//!   recorder killed at any moment leaves a file readable up to its last complete chunk.
//! - [`EpisodeReader`] reads finished files and crashed ones (no summary, no footer, a torn last chunk), and
//!   recordings made before the ROS 2 schemas (the codec's bytes), giving every message as wire bytes.
//! - [`LiveView`] serves the running system to Foxglove over its WebSocket protocol, in the same schemas.
//! - [`Ros2Schema`] decodes a CDR payload from its schema text alone, as a tool that knows no FALCON type.
//! - [`run_recorder`] follows `EpisodeControl` on the `episode` key and writes one file per episode.

mod live_view;
mod meta;
mod reader;
mod recorder;
mod schema_decode;
mod writer;

pub use live_view::{LiveView, LiveViewCounters};
pub use meta::{EpisodeMeta, METADATA_NAME};
pub use reader::{Episode, EpisodeReader, RecordError, RecordedMessage};
pub use recorder::{episode_file_name, run_recorder, RecorderStats};
pub use schema_decode::Ros2Schema;
pub use writer::{
    ros_topic, EpisodeWriter, WriteStats, CHUNK_MAX_BYTES, CHUNK_MAX_NS, KEY_METADATA, KIND_METADATA,
    LEGACY_MESSAGE_ENCODING, MESSAGE_ENCODING,
};
