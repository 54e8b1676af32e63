//! A dataset written by the writer reads back frame for frame, and its files have the layout LeRobot reads.

use std::collections::BTreeMap;
use std::path::PathBuf;

use falcon_lerobot::{DatasetSpec, DatasetWriter, Episode, Info, LeRobotDataset, RgbImage};

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("falcon-lerobot-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

fn spec() -> DatasetSpec {
    DatasetSpec {
        fps: 10,
        robot_type: Some("test_robot".into()),
        vectors: vec![
            ("observation.state".into(), vec!["a".into(), "b".into(), "c".into()]),
            ("action".into(), vec!["u".into(), "v".into()]),
        ],
        images: vec![("observation.images.cam".into(), 4, 6)],
        data_files_size_in_mb: 100,
    }
}

fn episode(task: &str, frames: usize, salt: u8) -> Episode {
    let mut ep = Episode { task: task.into(), ..Episode::default() };
    ep.timestamps = (0..frames).map(|i| i as f32 / 10.0).collect();
    ep.vectors.insert("observation.state".into(), (0..frames * 3).map(|i| i as f32 * 0.5 + f32::from(salt)).collect());
    ep.vectors.insert("action".into(), (0..frames * 2).map(|i| -(i as f32) - f32::from(salt)).collect());
    let images = (0..frames)
        .map(|f| {
            RgbImage::new(6, 4, (0..72).map(|p| (p as u8).wrapping_mul(3).wrapping_add(f as u8 + salt)).collect())
                .unwrap()
        })
        .collect();
    ep.images.insert("observation.images.cam".into(), images);
    ep
}

#[test]
fn episodes_round_trip_through_the_files() {
    let root = temp_dir("round-trip");
    let written = vec![episode("open the drawer", 7, 0), episode("close it", 3, 9), episode("open the drawer", 5, 4)];
    let mut writer = DatasetWriter::create(&root, spec()).unwrap();
    for ep in &written {
        writer.write_episode(ep).unwrap();
    }
    let summary = writer.finish().unwrap();
    assert_eq!((summary.episodes, summary.frames, summary.tasks, summary.data_files), (3, 15, 2, 1));

    for path in [
        "meta/info.json",
        "meta/stats.json",
        "meta/tasks.parquet",
        "meta/episodes/chunk-000/file-000.parquet",
        "data/chunk-000/file-000.parquet",
    ] {
        assert!(root.join(path).is_file(), "{path} missing");
    }
    let info = Info::load(&root).unwrap();
    assert_eq!(info.codebase_version, "v3.0");
    assert_eq!((info.total_episodes, info.total_frames, info.total_tasks, info.fps), (3, 15, 2, 10));
    assert_eq!(info.features["observation.images.cam"].shape, vec![4, 6, 3]);
    assert_eq!(info.features["action"].element_names().unwrap(), vec!["u", "v"]);
    let stats: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(root.join("meta/stats.json")).unwrap()).unwrap();
    assert_eq!(stats["action"]["count"], serde_json::json!([15]));
    assert_eq!(stats["observation.images.cam"]["mean"].as_array().unwrap().len(), 3);
    assert_eq!(stats["episode_index"]["max"], serde_json::json!([2.0]));

    let ds = LeRobotDataset::open(&root).unwrap();
    assert_eq!(ds.tasks, BTreeMap::from([(0, "open the drawer".to_string()), (1, "close it".to_string())]));
    assert_eq!(ds.episodes.iter().map(|e| e.length).collect::<Vec<_>>(), vec![7, 3, 5]);
    let read = ds.read_episodes(&["observation.state", "action", "observation.images.cam"]).unwrap();
    assert_eq!(read, written);
    // A subset of the features reads alone.
    let only_action = ds.read_episodes(&["action"]).unwrap();
    assert_eq!(only_action[1].vectors["action"], written[1].vectors["action"]);
    assert!(only_action[1].images.is_empty());
    let e = ds.read_episodes(&["observation.velocity"]).unwrap_err().to_string();
    assert!(e.contains("no feature `observation.velocity`") && e.contains("action"), "{e}");
    let _ = std::fs::remove_dir_all(&root);
}

#[test]
fn bad_episodes_and_folders_are_refused_by_name() {
    let root = temp_dir("refusals");
    let mut writer = DatasetWriter::create(&root, spec()).unwrap();
    let mut short = episode("t", 3, 0);
    short.vectors.get_mut("action").unwrap().pop();
    assert!(writer.write_episode(&short).unwrap_err().to_string().contains("feature `action`"));
    let mut wrong_size = episode("t", 2, 0);
    wrong_size.images.get_mut("observation.images.cam").unwrap()[1] = RgbImage::new(2, 2, vec![0; 12]).unwrap();
    assert!(writer.write_episode(&wrong_size).unwrap_err().to_string().contains("frame 1 is 2x2"));
    let mut extra = episode("t", 2, 0);
    extra.vectors.insert("reward".into(), vec![0.0; 2]);
    assert!(writer.write_episode(&extra).unwrap_err().to_string().contains("undeclared feature `reward`"));
    writer.write_episode(&episode("t", 2, 0)).unwrap();
    writer.finish().unwrap();
    // Never written over.
    assert!(DatasetWriter::create(&root, spec()).err().unwrap().to_string().contains("not empty"));

    // A video feature is named in the refusal.
    let mut info = Info::load(&root).unwrap();
    info.features.get_mut("observation.images.cam").unwrap().dtype = "video".into();
    info.write(&root).unwrap();
    let e = LeRobotDataset::open(&root).unwrap().read_episodes(&["observation.images.cam"]).unwrap_err().to_string();
    assert!(e.contains("`observation.images.cam` is stored as MP4 video"), "{e}");
    // A v2.1 dataset is refused with the version named.
    info.codebase_version = "v2.1".into();
    info.write(&root).unwrap();
    let e = format!("{:#}", LeRobotDataset::open(&root).unwrap_err());
    assert!(e.contains("codebase_version is v2.1"), "{e}");
    let _ = std::fs::remove_dir_all(&root);
}

#[test]
fn large_episodes_spread_over_several_data_files_and_read_back() {
    let root = temp_dir("rotation");
    let spec =
        DatasetSpec { images: vec![("observation.images.cam".into(), 256, 256)], data_files_size_in_mb: 1, ..spec() };
    // Noise does not compress: 6 frames of 256x256 are ~1.2 MB, so each episode closes its file.
    let noisy = |frames: usize, salt: u64| {
        let mut ep = episode("t", frames, salt as u8);
        let mut x = salt.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
        let images = (0..frames)
            .map(|_| {
                let rgb = (0..256 * 256 * 3)
                    .map(|_| {
                        x ^= x << 13;
                        x ^= x >> 7;
                        x ^= x << 17;
                        (x >> 32) as u8
                    })
                    .collect();
                RgbImage::new(256, 256, rgb).unwrap()
            })
            .collect();
        ep.images.insert("observation.images.cam".into(), images);
        ep
    };
    let written = vec![noisy(6, 1), noisy(6, 2), noisy(2, 3)];
    let mut writer = DatasetWriter::create(&root, spec).unwrap();
    for ep in &written {
        writer.write_episode(ep).unwrap();
    }
    let summary = writer.finish().unwrap();
    assert_eq!(summary.data_files, 3);
    for f in 0..3 {
        assert!(root.join(format!("data/chunk-000/file-{f:03}.parquet")).is_file());
    }
    let ds = LeRobotDataset::open(&root).unwrap();
    assert_eq!(ds.info.data_files_size_in_mb, 1);
    let read = ds.read_episodes(&["observation.images.cam", "observation.state", "action"]).unwrap();
    assert!(read == written, "the episodes differ after reading back from three files");
    let _ = std::fs::remove_dir_all(&root);
}
