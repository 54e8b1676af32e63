//! Episode files: round trip, crash tolerance (killed writer, torn last chunk) and refused inputs.

mod common;

use std::path::Path;

use common::*;
use falcon_common::codec::{encode, MessageKind};
use falcon_common::msg::{BaseState, CameraFrame, ClockTick, EpisodeControl, Latent};
use falcon_common::Keys;
use falcon_record::{EpisodeMeta, EpisodeReader, EpisodeWriter, RecordError, CHUNK_MAX_NS};

fn meta(id: u64) -> EpisodeMeta {
    EpisodeMeta {
        episode_id: id,
        task_id: "t1".into(),
        seed: 42,
        region: "kitchen".into(),
        extra: [("robot".to_string(), "go2".to_string())].into(),
    }
}

const MS: u64 = 1_000_000;
const BASE_STATES: u64 = 3500;

/// 3500 base states 1 ms apart: chunks close by log time after 1001 messages each, so the writer has closed
/// three chunks (messages 0..=3002) and holds the rest in its open chunk.
fn write_states(w: &mut EpisodeWriter, keys: &Keys) {
    for i in 0..BASE_STATES {
        w.write(&keys.base_state(), MessageKind::BaseState, i * MS, &encode(&base_state(i)).unwrap()).unwrap();
    }
}
const IN_CLOSED_CHUNKS: usize = 3003;

#[test]
fn round_trip_of_several_topics_and_kinds_with_metadata() {
    let dir = temp_dir("roundtrip");
    let path = dir.join("ep.mcap");
    let keys = Keys::new("go2").unwrap();
    let mut w = EpisodeWriter::create(&path, &meta(7)).unwrap();
    let mut expected = Vec::new();
    let mut put = |w: &mut EpisodeWriter, topic: String, kind, t: u64, bytes: Vec<u8>| {
        w.write(&topic, kind, t, &bytes).unwrap();
        expected.push((topic, t, bytes));
    };
    put(&mut w, keys.episode(), MessageKind::Episode, 0, encode(&reset(7)).unwrap());
    for i in 0..200u64 {
        put(&mut w, keys.base_state(), MessageKind::BaseState, 5 * MS * i + 1, encode(&base_state(i)).unwrap());
        if i % 10 == 0 {
            put(&mut w, keys.latent(), MessageKind::Latent, 5 * MS * i + 2, encode(&latent(i / 10)).unwrap());
        }
        if i % 2 == 0 {
            put(&mut w, keys.clock(), MessageKind::Clock, 5 * MS * i, encode(&tick(i)).unwrap());
        }
    }
    // Out of log-time order on purpose: the reader sorts.
    put(
        &mut w,
        keys.camera(falcon_common::msg::Camera::Wrist),
        MessageKind::CameraFrame,
        3,
        encode(&frame(1, 64)).unwrap(),
    );
    put(&mut w, keys.episode(), MessageKind::Episode, 1_000 * MS, encode(&result(7)).unwrap());
    let stats = w.finish().unwrap();
    assert_eq!(stats.messages as usize, expected.len());

    let ep = EpisodeReader::open(&path).unwrap();
    assert_eq!(ep.meta, meta(7));
    assert!(!ep.truncated, "{:?}", ep.truncation);
    assert_eq!(ep.messages.len(), expected.len());
    assert!(ep.messages.windows(2).all(|w| w[0].log_time_ns <= w[1].log_time_ns));
    let mut got: Vec<_> = ep.messages.iter().map(|m| (m.topic.clone(), m.log_time_ns, m.payload.clone())).collect();
    got.sort();
    expected.sort();
    assert_eq!(got, expected, "exact wire bytes come back");

    let mut topics = vec![
        keys.base_state(),
        keys.latent(),
        keys.clock(),
        keys.episode(),
        keys.camera(falcon_common::msg::Camera::Wrist),
    ];
    topics.sort();
    assert_eq!(ep.topics(), topics);
    let states: Vec<(u64, BaseState)> = ep.decode(&keys.base_state());
    assert_eq!(states.len(), 200);
    assert_eq!(states[17], (5 * MS * 17 + 1, base_state(17)));
    let latents: Vec<(u64, Latent)> = ep.decode(&keys.latent());
    assert_eq!(latents.len(), 20);
    assert_eq!(latents[3].1, latent(3));
    let frames: Vec<(u64, CameraFrame)> = ep.decode(&keys.camera(falcon_common::msg::Camera::Wrist));
    assert_eq!(frames, vec![(3, frame(1, 64))]);
    let control: Vec<(u64, EpisodeControl)> = ep.decode(&keys.episode());
    assert_eq!(control, vec![(0, reset(7)), (1_000 * MS, result(7))]);
    // Wrong type for the topic: every payload skipped and counted.
    let (wrong, skipped) = ep.decode_counted::<ClockTick>(&keys.base_state());
    assert!(wrong.is_empty());
    assert_eq!(skipped, 200);
    // Chunks close every second of log time: 0..=1 s spans two chunks (the camera frame went in the first).
    assert!(ep.chunks >= 1);
    println!(
        "round trip: {} messages, {} payload bytes, {} bytes on disk",
        stats.messages, stats.payload_bytes, stats.file_bytes
    );
}

fn check_states_prefix(ep: &falcon_record::Episode, keys: &Keys, count: usize) {
    assert_eq!(ep.meta, meta(1));
    let states: Vec<(u64, BaseState)> = ep.decode(&keys.base_state());
    assert_eq!(states.len(), count);
    for (i, (t, s)) in states.iter().enumerate() {
        assert_eq!((*t, s), (i as u64 * MS, &base_state(i as u64)));
    }
}

#[test]
fn a_writer_that_never_finishes_leaves_its_complete_chunks() {
    let dir = temp_dir("forget");
    let path = dir.join("ep.mcap");
    let keys = Keys::new("go2").unwrap();
    let mut w = EpisodeWriter::create(&path, &meta(1)).unwrap();
    write_states(&mut w, &keys);
    // No finish, no destructor: exactly what the disk holds when the process dies now.
    std::mem::forget(w);
    let ep = EpisodeReader::open(&path).unwrap();
    assert!(ep.truncated);
    assert_eq!(ep.chunks, 3);
    check_states_prefix(&ep, &keys, IN_CLOSED_CHUNKS);
    println!("forgotten writer: {} of {BASE_STATES} messages recovered ({:?})", ep.messages.len(), ep.truncation);
}

/// Runs as a child process of `a_killed_writer_process_leaves_its_complete_chunks`; a no-op otherwise.
#[test]
fn crash_child_writer() {
    let Ok(path) = std::env::var("FALCON_RECORD_CRASH_CHILD") else { return };
    let keys = Keys::new("go2").unwrap();
    let mut w = EpisodeWriter::create(&path, &meta(1)).unwrap();
    write_states(&mut w, &keys);
    std::process::abort();
}

#[test]
fn a_killed_writer_process_leaves_its_complete_chunks() {
    let dir = temp_dir("abort");
    let path = dir.join("ep.mcap");
    let status = std::process::Command::new(std::env::current_exe().unwrap())
        .args(["--exact", "crash_child_writer", "--nocapture", "--test-threads=1"])
        .env("FALCON_RECORD_CRASH_CHILD", &path)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .status()
        .unwrap();
    assert!(!status.success(), "the child must die mid-episode");
    let ep = EpisodeReader::open(&path).unwrap();
    assert!(ep.truncated);
    check_states_prefix(&ep, &Keys::new("go2").unwrap(), IN_CLOSED_CHUNKS);
}

fn finished_file(dir: &Path) -> (std::path::PathBuf, Vec<u8>) {
    let path = dir.join("full.mcap");
    let keys = Keys::new("go2").unwrap();
    let mut w = EpisodeWriter::create(&path, &meta(1)).unwrap();
    write_states(&mut w, &keys);
    w.finish().unwrap();
    let bytes = std::fs::read(&path).unwrap();
    (path, bytes)
}

#[test]
fn a_file_cut_in_its_last_chunk_keeps_the_chunks_before() {
    let dir = temp_dir("cut");
    let (path, bytes) = finished_file(&dir);
    let keys = Keys::new("go2").unwrap();
    let full = EpisodeReader::open(&path).unwrap();
    assert!(!full.truncated);
    assert_eq!(full.chunks, 4);
    check_states_prefix(&full, &keys, BASE_STATES as usize);

    let summary = mcap::read::Summary::read(&bytes).unwrap().expect("a summary");
    let last = summary.chunk_indexes.iter().max_by_key(|c| c.chunk_start_offset).unwrap();
    let cut = (last.chunk_start_offset + last.chunk_length / 2) as usize;
    let cut_path = dir.join("cut.mcap");
    std::fs::write(&cut_path, &bytes[..cut]).unwrap();
    let ep = EpisodeReader::open(&cut_path).unwrap();
    assert!(ep.truncated);
    assert_eq!(ep.chunks, 3);
    check_states_prefix(&ep, &keys, IN_CLOSED_CHUNKS);
    println!("cut at byte {cut} of {}: {} messages, {:?}", bytes.len(), ep.messages.len(), ep.truncation);

    // A flipped byte inside the last chunk fails its CRC: the chunk is dropped, the rest kept.
    let mut damaged = bytes.clone();
    damaged[(last.chunk_start_offset + last.chunk_length - 8) as usize] ^= 0xff;
    let damaged_path = dir.join("damaged.mcap");
    std::fs::write(&damaged_path, &damaged).unwrap();
    let ep = EpisodeReader::open(&damaged_path).unwrap();
    assert!(ep.truncated);
    check_states_prefix(&ep, &keys, IN_CLOSED_CHUNKS);
}

#[test]
fn every_cut_reads_a_prefix_or_names_the_file() {
    let dir = temp_dir("cuts");
    let (_, bytes) = finished_file(&dir);
    let keys = Keys::new("go2").unwrap();
    let cut_path = dir.join("cut.mcap");
    let mut last_count = 0;
    let step = (bytes.len() / 97).max(1);
    for cut in (0..bytes.len()).step_by(step).chain([bytes.len() - 1]) {
        std::fs::write(&cut_path, &bytes[..cut]).unwrap();
        match EpisodeReader::open(&cut_path) {
            Ok(ep) => {
                assert!(ep.truncated, "cut at {cut}");
                check_states_prefix(&ep, &keys, ep.messages.len());
                assert!(ep.messages.len() >= last_count, "cut at {cut}: fewer messages than a shorter cut");
                last_count = ep.messages.len();
            }
            Err(e) => {
                assert!(e.to_string().contains(&cut_path.display().to_string()), "{e}");
                assert!(
                    matches!(
                        e,
                        RecordError::Empty { .. } | RecordError::NotMcap { .. } | RecordError::NoMetadata { .. }
                    ),
                    "cut at {cut}: {e}"
                );
                assert_eq!(last_count, 0, "cut at {cut}: error after a readable shorter cut");
            }
        }
    }
    assert_eq!(last_count, BASE_STATES as usize, "a cut in the summary keeps every chunk");
}

#[test]
fn non_mcap_and_empty_files_are_refused_by_name() {
    let dir = temp_dir("refused");
    let empty = dir.join("empty.mcap");
    std::fs::write(&empty, b"").unwrap();
    let err = EpisodeReader::open(&empty).unwrap_err();
    assert!(matches!(err, RecordError::Empty { .. }), "{err}");
    assert!(err.to_string().contains(&empty.display().to_string()), "{err}");

    let text = dir.join("notes.txt");
    std::fs::write(&text, b"this is not an mcap file at all").unwrap();
    let err = EpisodeReader::open(&text).unwrap_err();
    assert!(matches!(err, RecordError::NotMcap { .. }), "{err}");
    assert!(err.to_string().contains(&text.display().to_string()), "{err}");

    let missing = dir.join("missing.mcap");
    let err = EpisodeReader::open(&missing).unwrap_err();
    assert!(matches!(err, RecordError::Io { .. }), "{err}");
    assert!(err.to_string().contains(&missing.display().to_string()), "{err}");

    // An MCAP file without the episode metadata (some other tool's recording).
    let foreign = dir.join("foreign.mcap");
    let mut w = mcap::Writer::new(std::io::BufWriter::new(std::fs::File::create(&foreign).unwrap())).unwrap();
    w.finish().unwrap();
    drop(w);
    let err = EpisodeReader::open(&foreign).unwrap_err();
    assert!(matches!(err, RecordError::NoMetadata { .. }), "{err}");
    assert!(err.to_string().contains("foreign.mcap"), "{err}");
}

#[test]
fn camera_frames_chunk_by_size_and_compress() {
    let dir = temp_dir("frames");
    let path = dir.join("frames.mcap");
    let keys = Keys::new("go2").unwrap();
    let topic = keys.camera(falcon_common::msg::Camera::Wrist);
    let mut w = EpisodeWriter::create(&path, &meta(1)).unwrap();
    // 40 frames of 224x224 (150 KB) within 40 ms of log time: only the size bound can close chunks.
    for i in 0..40 {
        w.write(&topic, MessageKind::CameraFrame, i * MS, &encode(&frame(i, 224)).unwrap()).unwrap();
    }
    let latent_w = |w: &mut EpisodeWriter, i: u64| {
        w.write(&keys.latent(), MessageKind::Latent, 40 * MS + i * CHUNK_MAX_NS / 10, &encode(&latent(i)).unwrap())
            .unwrap()
    };
    for i in 0..100 {
        latent_w(&mut w, i);
    }
    let stats = w.finish().unwrap();
    let ep = EpisodeReader::open(&path).unwrap();
    assert!(!ep.truncated);
    assert_eq!(ep.decode::<CameraFrame>(&topic).len(), 40);
    assert_eq!(ep.decode::<Latent>(&keys.latent()).len(), 100);
    // 6 MB of frames in <= ~1 MiB chunks, then 10 s of latents in 1 s chunks.
    assert!(ep.chunks >= 6 + 9, "{} chunks", ep.chunks);
    assert!(stats.file_bytes < stats.payload_bytes, "{stats:?}");
    println!(
        "frames+latents: {} messages, {} chunks, {} payload bytes -> {} bytes on disk ({:.1}%)",
        stats.messages,
        ep.chunks,
        stats.payload_bytes,
        stats.file_bytes,
        100.0 * stats.file_bytes as f64 / stats.payload_bytes as f64
    );
}

/// A recording made before the ROS 2 schemas: every channel `falcon-bincode`, the codec's bytes, no schema
/// text. Written here with the `mcap` crate the way the old writer did.
#[test]
fn recordings_in_the_old_codec_encoding_still_load() {
    let dir = temp_dir("legacy");
    let path = dir.join("old.mcap");
    let keys = Keys::new("go2").unwrap();
    {
        let file = std::io::BufWriter::new(std::fs::File::create(&path).unwrap());
        let mut w = mcap::WriteOptions::new().profile("falcon").create(file).unwrap();
        let metadata = [("episode_id", "3"), ("task_id", "t2"), ("seed", "9"), ("region", "left")];
        let metadata = metadata.iter().map(|(k, v)| (k.to_string(), v.to_string())).collect();
        w.write_metadata(&mcap::records::Metadata { name: falcon_record::METADATA_NAME.into(), metadata }).unwrap();
        let schema = w.add_schema("falcon.BaseState", "falcon-codec-v1", &[]).unwrap();
        let kind = [("falcon.kind".to_string(), (MessageKind::BaseState as u8).to_string())].into();
        let channel = w.add_channel(schema, &keys.base_state(), "falcon-bincode", &kind).unwrap();
        for i in 0..5u64 {
            let header = mcap::records::MessageHeader {
                channel_id: channel,
                sequence: i as u32,
                log_time: i * MS,
                publish_time: i * MS,
            };
            w.write_to_known_channel(&header, &encode(&base_state(i)).unwrap()).unwrap();
        }
        w.finish().unwrap();
    }
    let episode = EpisodeReader::open(&path).unwrap();
    assert!(!episode.truncated, "{:?}", episode.truncation);
    assert_eq!((episode.meta.episode_id, episode.meta.region.as_str()), (3, "left"));
    let states: Vec<(u64, BaseState)> = episode.decode(&keys.base_state());
    assert_eq!(states, (0..5).map(|i| (i * MS, base_state(i))).collect::<Vec<_>>());
    assert_eq!(episode.undecodable, 0);
    std::fs::remove_dir_all(&dir).unwrap();
}

/// The new files: ROS 2 topic names (the key kept in the channel metadata), CDR, and a message whose CDR does
/// not decode is counted and left out, not fatal to the episode.
#[test]
fn channels_carry_ros_names_and_a_corrupt_cdr_message_is_counted_and_left_out() {
    let dir = temp_dir("rosnames");
    let path = dir.join("ep.mcap");
    let keys = Keys::new("robot-1").unwrap();
    let mut w = EpisodeWriter::create(&path, &meta(1)).unwrap();
    for i in 0..3 {
        w.write(&keys.base_state(), MessageKind::BaseState, i * MS, &encode(&base_state(i)).unwrap()).unwrap();
    }
    w.finish().unwrap();
    let bytes = std::fs::read(&path).unwrap();
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    let channel = summary.channels.values().next().unwrap();
    assert_eq!(channel.topic, "/falcon/robot_1/base/state", "a ROS 2 name: no '-'");
    assert_eq!(channel.metadata["falcon.key"], keys.base_state());
    assert_eq!(channel.message_encoding, "cdr");
    assert_eq!(channel.schema.as_ref().unwrap().name, "falcon_msgs/msg/BaseState");

    // The same file with the second message's CDR encapsulation broken (its header bytes, found by content).
    let (cdr, _) = falcon_common::ros2::wire_to_cdr(MessageKind::BaseState, &encode(&base_state(1)).unwrap()).unwrap();
    let plain = {
        // Rewritten uncompressed, so the message bytes can be found and changed in place.
        let out = dir.join("plain.mcap");
        let file = std::io::BufWriter::new(std::fs::File::create(&out).unwrap());
        // No chunks (so no chunk CRC covers the bytes changed below), metadata first as our writer puts it.
        let mut p = mcap::WriteOptions::new().use_chunks(false).create(file).unwrap();
        let meta = mcap::records::Metadata {
            name: falcon_record::METADATA_NAME.into(),
            metadata: [("episode_id", "1"), ("task_id", "t1"), ("seed", "42"), ("region", "kitchen")]
                .iter()
                .map(|(k, v)| (k.to_string(), v.to_string()))
                .collect(),
        };
        p.write_metadata(&meta).unwrap();
        for m in mcap::MessageStream::new(&bytes).unwrap() {
            p.write(&m.unwrap()).unwrap();
        }
        p.finish().unwrap();
        std::fs::read(&out).unwrap()
    };
    let at = plain.windows(cdr.len()).position(|w| w == cdr.as_slice()).expect("the message's CDR in the file");
    let mut broken = plain.clone();
    broken[at] = 0x7f; // no longer a CDR encapsulation header
    let broken_path = dir.join("broken.mcap");
    std::fs::write(&broken_path, &broken).unwrap();
    let episode = EpisodeReader::open(&broken_path).unwrap();
    let states: Vec<(u64, BaseState)> = episode.decode(&keys.base_state());
    assert_eq!(states.iter().map(|s| s.0).collect::<Vec<_>>(), [0, 2 * MS]);
    assert_eq!(episode.undecodable, 1);
    assert!(
        episode.undecodable_reason.as_deref().unwrap().contains("encapsulation"),
        "{:?}",
        episode.undecodable_reason
    );
    std::fs::remove_dir_all(&dir).unwrap();
}
