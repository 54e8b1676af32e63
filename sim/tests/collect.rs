//! Demonstration collection into MCAP and the top-down picture.

use std::path::PathBuf;

use falcon_common::config::FalconConfig;
use falcon_common::msg::{
    ArmJointCommand, ArmState, ArmTarget, BaseCommand, BaseState, Camera, CameraFrame, CommandSource, EpisodeControl,
};
use falcon_common::Keys;
use falcon_record::EpisodeReader;
use falcon_sim::collect::collect;
use falcon_sim::task::TaskDef;

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("falcon-sim-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

/// A short Task 2: the experts finish within the limit anyway; the limit bounds the test's run time.
fn short_t2() -> TaskDef {
    let mut task = TaskDef::load("t2").unwrap();
    task.time_limit_s = 6.0;
    task
}

#[test]
fn collected_episodes_read_back_with_every_stream() {
    let config = FalconConfig::default();
    let keys = Keys::new(&config.robot).unwrap();
    let dir = temp_dir("collect");
    let size = 32;
    let summary = collect(&short_t2(), "center", 2, 3, &dir, size, &config).unwrap();
    assert_eq!(summary.episodes.len(), 2);
    assert_eq!(summary.stages, ["Navigation", "Place Toy", "Close Drawer"]);
    let table = summary.to_string();
    assert!(table.contains("Navigation") && table.contains("/2"), "{table}");

    for (i, collected) in summary.episodes.iter().enumerate() {
        let episode = EpisodeReader::open(&collected.file.path).unwrap();
        assert!(!episode.truncated, "{:?}", episode.truncation);
        let report = &collected.report;
        assert_eq!(episode.meta.episode_id, i as u64);
        assert_eq!(episode.meta.task_id, "t2");
        assert_eq!(episode.meta.seed, 3 + i as u64);
        assert_eq!(episode.meta.region, "center");
        assert_eq!(episode.meta.extra["success"], report.success.to_string());
        assert_eq!(episode.meta.extra["reason"], report.reason);
        assert!(episode.meta.extra["instruction"].contains("drawer"));

        let mut expected: Vec<String> = Camera::ALL.iter().map(|&c| keys.camera(c)).collect();
        expected.extend([
            keys.arm_state(),
            keys.base_state(),
            keys.base_cmd(),
            keys.arm_target(),
            keys.arm_joint_cmd(),
            keys.episode(),
        ]);
        expected.sort();
        assert_eq!(episode.topics(), expected);

        // Cameras decode at the requested size, body at 4x the wrist rate.
        let mut counts = Vec::new();
        for camera in Camera::ALL {
            let (frames, bad) = episode.decode_counted::<CameraFrame>(&keys.camera(camera));
            assert_eq!(bad, 0);
            assert!(frames.iter().all(|(t, f)| f.camera == camera
                && f.width == size
                && f.height == size
                && f.rgb8.len() == (size * size * 3) as usize
                && f.stamp_ns == *t));
            counts.push(frames.len() as f64);
        }
        let (wrist, body, head) = (counts[0], counts[1], counts[2]);
        assert!(wrist > 10.0, "{counts:?}");
        assert_eq!(wrist, head);
        assert!((body / wrist - 4.0).abs() < 0.3, "body/wrist = {}", body / wrist);
        let duration = report.duration_s as f64;
        assert!((wrist - 15.0 * duration).abs() <= 1.5, "{wrist} wrist frames in {duration} s");

        // Rates of the other streams, stamps equal to log times (simulated time).
        let steps = (duration * 100.0).round() as usize;
        let arm: Vec<(u64, ArmState)> = episode.decode(&keys.arm_state());
        let base: Vec<(u64, BaseState)> = episode.decode(&keys.base_state());
        let cmds: Vec<(u64, BaseCommand)> = episode.decode(&keys.base_cmd());
        let targets: Vec<(u64, ArmTarget)> = episode.decode(&keys.arm_target());
        let joints: Vec<(u64, ArmJointCommand)> = episode.decode(&keys.arm_joint_cmd());
        assert_eq!(arm.len(), steps.div_ceil(2));
        assert_eq!(base.len(), arm.len());
        assert_eq!(cmds.len(), arm.len());
        assert_eq!(targets.len(), steps);
        assert_eq!(joints.len(), steps);
        assert!(cmds.iter().all(|(t, c)| c.source == CommandSource::Policy && c.stamp_ns == *t));
        assert!(arm.iter().all(|(t, s)| s.stamp_ns == *t) && targets.iter().all(|(t, s)| s.stamp_ns == *t));
        assert!(targets.windows(2).all(|w| w[1].0 - w[0].0 == 10_000_000), "100 Hz on simulated time");

        // Reset first, Result last, matching the summary.
        let control: Vec<(u64, EpisodeControl)> = episode.decode(&keys.episode());
        assert_eq!(control.len(), 2);
        assert_eq!(
            control[0],
            (
                0,
                EpisodeControl::Reset {
                    episode_id: i as u64,
                    task_id: "t2".into(),
                    seed: 3 + i as u64,
                    region: "center".into()
                }
            )
        );
        let (t_end, result) = &control[1];
        assert_eq!(*t_end, episode.messages.last().unwrap().log_time_ns);
        assert!((*t_end as f64 / 1e9 - duration).abs() < 0.011, "Result at the end of the episode");
        match result {
            EpisodeControl::Result { episode_id, success, reason, stages, duration_s } => {
                assert_eq!(*episode_id, i as u64);
                assert_eq!(*success, report.success);
                assert_eq!(reason, &report.reason);
                assert_eq!(stages, &report.stages);
                assert_eq!(*duration_s, report.duration_s);
            }
            other => panic!("last episode message is {other:?}"),
        }
    }
    // A tool that knows only the file's schemas (Foxglove, rosbag2) decodes every message of every channel.
    for collected in &summary.episodes {
        let per_channel = decode_with_the_files_schemas_alone(&collected.file.path);
        assert_eq!(per_channel.len(), 9, "{per_channel:?}");
        let wrist = per_channel.iter().find(|(topic, ..)| topic.ends_with("/cam/wrist")).expect("the wrist camera");
        assert_eq!(wrist.1, "sensor_msgs/msg/Image");
        assert!(per_channel.iter().all(|(topic, _, n)| topic.starts_with('/') && *n > 0), "{per_channel:?}");
    }
    // The stage-wise counts are the episodes' stage results.
    for (stage, &n) in summary.stages.iter().zip(&summary.reached) {
        assert_eq!(n, summary.episodes.iter().filter(|e| e.report.succeeded(stage)).count() as u64);
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn picture_writes_a_png_of_the_requested_size() {
    let config = FalconConfig::default();
    let dir = temp_dir("picture");
    let out = dir.join("top-down.png");
    let summary = falcon_sim::picture::picture(&short_t2(), 1, &out, 200, &config).unwrap();
    assert_eq!(summary.regions.len(), 3);
    assert!(summary.trajectories.iter().all(|t| t.points.len() > 10));
    let bytes = std::fs::read(&out).unwrap();
    assert!(bytes.len() > 1000);
    let decoder = png::Decoder::new(std::io::Cursor::new(bytes));
    let reader = decoder.read_info().unwrap();
    assert_eq!((reader.info().width, reader.info().height), (200, 200));
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Reads an MCAP file with the `mcap` crate and decodes every message with [`Ros2Schema`] from the schema text
/// its channel names, nothing of FALCON's codec. Returns (topic, schema name, messages) per channel.
fn decode_with_the_files_schemas_alone(path: &std::path::Path) -> Vec<(String, String, usize)> {
    let bytes = std::fs::read(path).unwrap();
    let summary = mcap::Summary::read(&bytes).unwrap().expect("a finished file has a summary");
    let mut counts = std::collections::BTreeMap::new();
    let mut schemas = std::collections::HashMap::new();
    for message in mcap::MessageStream::new(&bytes).unwrap() {
        let message = message.unwrap();
        let channel = &message.channel;
        assert_eq!(channel.message_encoding, "cdr", "{}", channel.topic);
        let schema = channel.schema.as_ref().expect("every channel has a schema");
        assert_eq!(schema.encoding, "ros2msg", "{}", channel.topic);
        let parsed = schemas.entry(schema.id).or_insert_with(|| {
            let text = std::str::from_utf8(&schema.data).unwrap();
            falcon_record::Ros2Schema::parse(&schema.name, text).unwrap_or_else(|e| panic!("{}: {e}", schema.name))
        });
        parsed.decode(&message.data).unwrap_or_else(|e| panic!("{} at {}: {e}", channel.topic, message.log_time));
        *counts.entry((channel.topic.clone(), schema.name.clone())).or_insert(0) += 1;
    }
    assert_eq!(summary.stats.map(|s| s.message_count), Some(counts.values().sum::<usize>() as u64));
    counts.into_iter().map(|((topic, name), n)| (topic, name, n)).collect()
}
