//! The recorder: every data key of one robot into one MCAP file per episode.
//!
//! Zenoh callbacks only validate and queue (bounded, never blocking the session); the calling thread owns
//! the file, follows `EpisodeControl` on the `episode` key and closes chunks that go quiet.

use std::fmt;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{self, RecvTimeoutError, TrySendError};
use std::sync::Arc;
use std::time::Duration;

use falcon_common::codec::{self, DecodeError, MessageKind};
use falcon_common::msg::{
    ArmJointCommand, ArmState, ArmTarget, BaseCommand, BaseState, CameraFrame, ClockTick, EStop, EpisodeControl,
    Latent, LegJointCommand, OperatorInput, SideStatus,
};
use falcon_common::transport::Node;

use crate::meta::EpisodeMeta;
use crate::writer::{EpisodeWriter, WriteStats};

/// Messages waiting for the writer thread; beyond this the newest are dropped (and counted).
const QUEUE: usize = 1024;
const POLL: Duration = Duration::from_millis(50);

/// What a recorder run did.
#[derive(Debug, Clone, Default)]
pub struct RecorderStats {
    /// Samples that arrived on the data keys.
    pub received: u64,
    /// Messages stored in an episode file.
    pub written: u64,
    /// Valid messages that arrived while no episode was open.
    pub outside_episode: u64,
    /// Payloads the codec refused (malformed, oversized, wrong kind or version, invalid values).
    pub dropped_invalid: u64,
    /// Samples on a key that carries no known message kind.
    pub dropped_unknown_key: u64,
    /// Valid messages dropped because the writer fell behind.
    pub dropped_queue_full: u64,
    /// Episodes opened by a `Reset`.
    pub episodes: u64,
    /// Episodes closed by their `Result`.
    pub completed: u64,
    /// Episodes closed by a new `Reset` or by the recorder stopping.
    pub interrupted: u64,
    /// `Result`s for an episode other than the open one (ignored).
    pub mismatched_results: u64,
    /// Every file closed, in order.
    pub files: Vec<WriteStats>,
}

impl fmt::Display for RecorderStats {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "episodes: {} ({} completed, {} interrupted), messages: {} received, {} written, {} outside an episode",
            self.episodes, self.completed, self.interrupted, self.received, self.written, self.outside_episode
        )?;
        writeln!(
            f,
            "dropped: {} invalid, {} unknown key, {} writer behind, {} mismatched results",
            self.dropped_invalid, self.dropped_unknown_key, self.dropped_queue_full, self.mismatched_results
        )?;
        for file in &self.files {
            writeln!(
                f,
                "  {}: {} messages, {} chunks, {} payload bytes -> {} bytes on disk",
                file.path.display(),
                file.messages,
                file.chunks,
                file.payload_bytes,
                file.file_bytes
            )?;
        }
        Ok(())
    }
}

/// `episode-{id:06}-{task}-seed{seed}.mcap`, with the task reduced to `[A-Za-z0-9_.-]`.
pub fn episode_file_name(episode_id: u64, task_id: &str, seed: u64) -> String {
    let task: String =
        task_id.chars().map(|c| if c.is_ascii_alphanumeric() || "_.-".contains(c) { c } else { '_' }).collect();
    let task = if task.is_empty() { "task".to_string() } else { task };
    format!("episode-{episode_id:06}-{task}-seed{seed}.mcap")
}

struct Incoming {
    key: String,
    kind: MessageKind,
    log_time_ns: u64,
    payload: Vec<u8>,
    control: Option<EpisodeControl>,
}

#[derive(Default)]
struct Counters {
    received: AtomicU64,
    invalid: AtomicU64,
    unknown_key: AtomicU64,
    queue_full: AtomicU64,
}

/// Validates a payload with the codec for the kind its key carries.
fn check(kind: MessageKind, bytes: &[u8]) -> Result<Option<EpisodeControl>, DecodeError> {
    use codec::decode;
    match kind {
        MessageKind::Latent => decode::<Latent>(bytes).map(|_| None),
        MessageKind::CameraFrame => decode::<CameraFrame>(bytes).map(|_| None),
        MessageKind::ArmState => decode::<ArmState>(bytes).map(|_| None),
        MessageKind::BaseState => decode::<BaseState>(bytes).map(|_| None),
        MessageKind::BaseCommand => decode::<BaseCommand>(bytes).map(|_| None),
        MessageKind::ArmTarget => decode::<ArmTarget>(bytes).map(|_| None),
        MessageKind::ArmJointCommand => decode::<ArmJointCommand>(bytes).map(|_| None),
        MessageKind::LegJointCommand => decode::<LegJointCommand>(bytes).map(|_| None),
        MessageKind::EStop => decode::<EStop>(bytes).map(|_| None),
        MessageKind::Clock => decode::<ClockTick>(bytes).map(|_| None),
        MessageKind::Episode => decode::<EpisodeControl>(bytes).map(Some),
        MessageKind::OperatorInput => decode::<OperatorInput>(bytes).map(|_| None),
        MessageKind::SideStatus => decode::<SideStatus>(bytes).map(|_| None),
    }
}

struct Open {
    episode_id: u64,
    writer: EpisodeWriter,
}

/// Records every data key of `node`'s robot into `out_dir`, one file per episode, until `stop()` is true
/// (polled every 50 ms). An episode still open then is finished and counted as interrupted.
pub fn run_recorder(node: &Node, out_dir: &Path, stop: impl Fn() -> bool) -> anyhow::Result<RecorderStats> {
    std::fs::create_dir_all(out_dir)
        .map_err(|e| anyhow::anyhow!("creating the recording directory {}: {e}", out_dir.display()))?;
    let counters = Arc::new(Counters::default());
    let (tx, rx) = mpsc::sync_channel::<Incoming>(QUEUE);
    let keys = node.keys().clone();
    let mut subscriptions = Vec::new();
    for key in keys.data_keys() {
        let counters = counters.clone();
        let tx = tx.clone();
        let keys = keys.clone();
        let clock = node.clock().clone();
        subscriptions.push(node.subscribe_raw(key, move |key, bytes| {
            let log_time_ns = clock.now_ns();
            counters.received.fetch_add(1, Ordering::Relaxed);
            let Some(kind) = keys.kind_of(key) else {
                counters.unknown_key.fetch_add(1, Ordering::Relaxed);
                return;
            };
            let control = match check(kind, bytes) {
                Ok(control) => control,
                Err(e) => {
                    let n = counters.invalid.fetch_add(1, Ordering::Relaxed) + 1;
                    if n == 1 || n % 1000 == 0 {
                        tracing::warn!(key, dropped = n, "recorder dropping message: {e}");
                    }
                    return;
                }
            };
            let msg = Incoming { key: key.to_string(), kind, log_time_ns, payload: bytes.to_vec(), control };
            if let Err(TrySendError::Full(_)) = tx.try_send(msg) {
                counters.queue_full.fetch_add(1, Ordering::Relaxed);
            }
        })?);
    }
    drop(tx);
    tracing::info!(dir = %out_dir.display(), keys = subscriptions.len(), "recorder up");

    let mut stats = RecorderStats::default();
    let mut open: Option<Open> = None;
    let result = (|| -> anyhow::Result<()> {
        while !stop() {
            match rx.recv_timeout(POLL) {
                Ok(msg) => handle(node, out_dir, msg, &mut open, &mut stats)?,
                Err(RecvTimeoutError::Timeout) => {}
                Err(RecvTimeoutError::Disconnected) => break,
            }
            if let Some(o) = open.as_mut() {
                o.writer.flush_if_older(node.clock().now_ns())?;
            }
        }
        Ok(())
    })();
    drop(subscriptions);
    if let Some(o) = open.take() {
        stats.interrupted += 1;
        let file = o.writer.finish()?;
        tracing::info!(file = %file.path.display(), messages = file.messages, "episode interrupted");
        stats.files.push(file);
    }
    result?;
    stats.received = counters.received.load(Ordering::Relaxed);
    stats.dropped_invalid = counters.invalid.load(Ordering::Relaxed);
    stats.dropped_unknown_key = counters.unknown_key.load(Ordering::Relaxed);
    stats.dropped_queue_full = counters.queue_full.load(Ordering::Relaxed);
    Ok(stats)
}

fn handle(
    node: &Node,
    out_dir: &Path,
    msg: Incoming,
    open: &mut Option<Open>,
    stats: &mut RecorderStats,
) -> anyhow::Result<()> {
    match &msg.control {
        Some(EpisodeControl::Reset { episode_id, task_id, seed, region }) => {
            // A repeated Reset of the open episode (senders repeat control messages) is just recorded.
            if open.as_ref().is_none_or(|o| o.episode_id != *episode_id) {
                if let Some(o) = open.take() {
                    stats.interrupted += 1;
                    stats.files.push(o.writer.finish()?);
                }
                let mut extra = std::collections::BTreeMap::new();
                if let Some(robot) = msg.key.strip_prefix("falcon/").and_then(|k| k.split('/').next()) {
                    extra.insert("robot".to_string(), robot.to_string());
                }
                extra.insert("recorder_zid".to_string(), node.session().zid().to_string());
                extra.insert("opened_ns".to_string(), msg.log_time_ns.to_string());
                let meta = EpisodeMeta {
                    episode_id: *episode_id,
                    task_id: task_id.clone(),
                    seed: *seed,
                    region: region.clone(),
                    extra,
                };
                let path = unused_path(out_dir, &episode_file_name(*episode_id, task_id, *seed));
                tracing::info!(file = %path.display(), "episode {episode_id} started");
                *open = Some(Open { episode_id: *episode_id, writer: EpisodeWriter::create(&path, &meta)? });
                stats.episodes += 1;
                node.set_status(serde_json::json!({ "recording": path.display().to_string() }));
            }
            write(open.as_mut(), &msg, stats)
        }
        Some(EpisodeControl::Result { episode_id, .. }) => match open.take() {
            Some(mut o) if o.episode_id == *episode_id => {
                write(Some(&mut o), &msg, stats)?;
                let file = o.writer.finish()?;
                tracing::info!(file = %file.path.display(), messages = file.messages, "episode {episode_id} recorded");
                stats.completed += 1;
                stats.files.push(file);
                node.set_status(serde_json::json!({ "recording": null, "episodes": stats.files.len() }));
                Ok(())
            }
            other => {
                if other.is_some() {
                    stats.mismatched_results += 1;
                    tracing::warn!("Result for episode {episode_id} while another episode is open: ignored");
                }
                *open = other;
                if open.is_none() {
                    stats.outside_episode += 1;
                }
                Ok(())
            }
        },
        _ => write(open.as_mut(), &msg, stats),
    }
}

fn write(open: Option<&mut Open>, msg: &Incoming, stats: &mut RecorderStats) -> anyhow::Result<()> {
    match open {
        Some(o) => {
            o.writer.write(&msg.key, msg.kind, msg.log_time_ns, &msg.payload)?;
            stats.written += 1;
        }
        None => stats.outside_episode += 1,
    }
    Ok(())
}

/// `dir/name`, or `dir/name` with `-2`, `-3`, ... before the extension when it exists (never overwrite).
fn unused_path(dir: &Path, name: &str) -> PathBuf {
    let first = dir.join(name);
    if !first.exists() {
        return first;
    }
    let stem = name.trim_end_matches(".mcap");
    (2..).map(|n| dir.join(format!("{stem}-{n}.mcap"))).find(|p| !p.exists()).expect("an unused file name")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn file_names_are_safe() {
        assert_eq!(episode_file_name(3, "t1", 42), "episode-000003-t1-seed42.mcap");
        assert_eq!(episode_file_name(1234567, "pick up/cup ..", 0), "episode-1234567-pick_up_cup_..-seed0.mcap");
        assert_eq!(episode_file_name(1, "", 1), "episode-000001-task-seed1.mcap");
    }

    #[test]
    fn existing_files_are_never_overwritten() {
        let dir = std::env::temp_dir().join(format!("falcon-record-unused-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let name = episode_file_name(1, "t", 1);
        assert_eq!(unused_path(&dir, &name), dir.join(&name));
        std::fs::write(dir.join(&name), b"x").unwrap();
        assert_eq!(unused_path(&dir, &name), dir.join("episode-000001-t-seed1-2.mcap"));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
