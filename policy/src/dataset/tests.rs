//! Dataset tests on episodes recorded by the simulator's collector.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use falcon_common::codec::MessageKind;
use falcon_common::config::FalconConfig;
use falcon_common::msg::Latent;
use falcon_common::{encode, Keys};
use falcon_record::{EpisodeReader, EpisodeWriter};
use falcon_sim::collect::{collect, CollectSummary};
use falcon_sim::task::TaskDef;
use rand::SeedableRng;

use super::*;

const IMAGE: u32 = 32;

struct Collected {
    dir: PathBuf,
    summary: CollectSummary,
}

/// Two short Task 2 episodes at 32 px, recorded once per test binary.
fn collected() -> &'static Collected {
    static ONCE: OnceLock<Collected> = OnceLock::new();
    ONCE.get_or_init(|| {
        let dir = temp_dir("collected");
        let mut task = TaskDef::load("t2").unwrap();
        task.time_limit_s = 6.0;
        let summary = collect(&task, "center", 2, 3, &dir, IMAGE, &FalconConfig::default()).unwrap();
        Collected { dir, summary }
    })
}

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("falcon-policy-dataset-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn config() -> DatasetConfig {
    DatasetConfig { crop: Some(28), val_fraction: 0.5, ..DatasetConfig::default() }
}

fn within_unit(values: &[f32]) -> bool {
    values.iter().all(|v| v.is_finite() && (-1.0 - 1e-5..=1.0 + 1e-5).contains(v))
}

#[test]
fn both_sides_load_at_the_policy_rate_with_their_spaces() {
    let c = collected();
    for side in [Side::Arm, Side::Base] {
        let (ds, report) = Dataset::load(std::slice::from_ref(&c.dir), side, &config()).unwrap();
        eprintln!("{} side: {report}", side.name());
        assert!(report.skipped.is_empty(), "{report}");
        assert_eq!(report.loaded.len(), 2);
        for (loaded, episode) in report.loaded.iter().zip(&c.summary.episodes) {
            // ~10 Hz over the recorded duration, every tick a window end.
            let expected = (episode.report.duration_s as f64 * 10.0).floor() as usize;
            assert!(loaded.ticks.abs_diff(expected) <= 2, "{} ticks for {} s", loaded.ticks, episode.report.duration_s);
            assert_eq!(loaded.samples, loaded.ticks);
            assert_eq!(loaded.stale_ticks, 0);
            assert!(loaded.skew.iter().all(|s| s.max_ns <= 100_000_000), "{:?}", loaded.skew);
        }
        assert_eq!(ds.len(), report.loaded.iter().map(|e| e.samples).sum::<usize>());
        assert_eq!(ds.image_side(), IMAGE as usize);
        assert_eq!(ds.latent_dim(), None);
        for e in ds.episodes() {
            assert_eq!(e.images.len(), 2);
            assert!(e.images.iter().all(|cam| cam.len() == e.ticks() && cam.iter().all(|i| i.len() == 32 * 32 * 3)));
            assert_eq!(e.proprio.len(), e.ticks() * side.proprio_dim());
            assert_eq!(e.action.len(), e.ticks() * side.action_dim());
            assert!(e.tick_ns.windows(2).all(|w| w[1] - w[0] == 100_000_000));
        }

        // The split holds out whole episodes.
        let split = ds.split();
        assert_eq!(split.train.len() + split.val.len(), 2);
        assert!(split.train.iter().all(|e| !split.val.contains(e)));
        let (train, val) = (ds.train_indices(), ds.val_indices());
        assert!(!train.is_empty() && !val.is_empty());
        assert_eq!(train.len() + val.len(), ds.len());
        assert!(train.iter().all(|&i| split.train.contains(&ds.samples()[i].episode)));
        assert!(val.iter().all(|&i| split.val.contains(&ds.samples()[i].episode)));

        let mut rng = rand::rngs::StdRng::seed_from_u64(5);
        let batch = ds.batch(&train, &mut rng, true);
        let (b, p, a) = (train.len(), side.proprio_dim(), side.action_dim());
        assert_eq!(batch.image_shape, [b, 2, 3, 28, 28]);
        assert_eq!(batch.cameras, side.cameras());
        assert!(batch.images.iter().all(|i| i.len() == b * 2 * 3 * 28 * 28));
        assert!(batch.images.iter().flatten().all(|v| (0.0..=1.0).contains(v)));
        assert_eq!(batch.proprio_shape, [b, 2, p]);
        assert_eq!(batch.proprio.len(), b * 2 * p);
        assert_eq!(batch.action_shape, [b, 16, a]);
        assert_eq!(batch.actions.len(), b * 16 * a);
        assert!(batch.latent.is_none() && batch.latent_shape.is_none());
        // Fitted on the training split: its samples lie in [-1, 1].
        assert!(within_unit(&batch.proprio) && within_unit(&batch.actions));
        // Some dimension actually spans the range.
        assert!(batch.actions.iter().any(|&v| v <= -0.999) && batch.actions.iter().any(|&v| v >= 0.999));

        // Chunk alignment (Chi et al.): the chunk starts at the window's first tick; unnormalised values are
        // exactly the episode's.
        for (row, &i) in train.iter().enumerate() {
            let (obs, act) = ds.sample_ticks(i);
            let s = &ds.samples()[i];
            assert_eq!(obs.len(), 2);
            assert_eq!(act.len(), 16);
            assert_eq!(act[0], obs[0], "sample {i}");
            assert_eq!(*obs.last().unwrap(), s.end);
            if s.end > s.run.start {
                assert_eq!(obs[0], s.end - 1);
            }
            let mut chunk = batch.actions[row * 16 * a..(row + 1) * 16 * a].to_vec();
            ds.stats().action.unnormalize(&mut chunk);
            let episode = &ds.episodes()[s.episode];
            for (j, &k) in act.iter().enumerate() {
                for (x, y) in chunk[j * a..(j + 1) * a].iter().zip(episode.action_at(k)) {
                    assert!((x - y).abs() < 1e-4, "sample {i} step {j}: {x} vs {y}");
                }
            }
        }
        // Edge padding repeats the last action.
        let last = *train.last().unwrap();
        let (_, act) = ds.sample_ticks(last);
        assert!(act[1..].iter().all(|&k| k == ds.samples()[last].run.end - 1));

        // Deterministic under a seed; evaluation crops are centred (and thus seed-independent).
        let again = ds.batch(&train[..4], &mut rand::rngs::StdRng::seed_from_u64(5), true);
        let first = ds.batch(&train[..4], &mut rand::rngs::StdRng::seed_from_u64(5), true);
        assert_eq!(again.images, first.images);
        let e1 = ds.batch(&val, &mut rand::rngs::StdRng::seed_from_u64(1), false);
        let e2 = ds.batch(&val, &mut rand::rngs::StdRng::seed_from_u64(2), false);
        assert_eq!(e1.images, e2.images);

        // Statistics survive the checkpoint (serde) unchanged.
        let json = serde_json::to_string(ds.stats()).unwrap();
        assert_eq!(&serde_json::from_str::<Normalizers>(&json).unwrap(), ds.stats());
    }
}

#[test]
fn corrupt_truncated_and_garbage_files_are_named_and_skipped() {
    let c = collected();
    let dir = temp_dir("damaged");
    let files = episode_files(std::slice::from_ref(&c.dir)).unwrap();
    assert_eq!(files.len(), 2);
    for f in &files {
        std::fs::copy(f, dir.join(f.file_name().unwrap())).unwrap();
    }
    let bytes = std::fs::read(&files[0]).unwrap();
    let truncated = dir.join("truncated.mcap");
    std::fs::write(&truncated, &bytes[..bytes.len() / 2]).unwrap();
    let garbage = dir.join("garbage.mcap");
    std::fs::write(&garbage, b"this is not an episode at all").unwrap();
    let empty = dir.join("empty.mcap");
    std::fs::write(&empty, b"").unwrap();
    std::fs::write(dir.join("notes.txt"), b"ignored: not .mcap").unwrap();

    let (ds, report) = Dataset::load(std::slice::from_ref(&dir), Side::Arm, &config()).unwrap();
    eprintln!("{report}");
    assert_eq!(report.loaded.len(), 2);
    assert_eq!(ds.episodes().len(), 2);
    let reason = |p: &Path| report.skipped.iter().find(|s| s.path == p).map(|s| s.reason.clone());
    assert!(reason(&truncated).unwrap().contains("truncated"), "{report}");
    assert!(reason(&garbage).unwrap().contains("not an MCAP"), "{report}");
    assert!(reason(&empty).unwrap().contains("empty"), "{report}");
    assert_eq!(report.skipped.len(), 3);
    assert!(report.to_string().contains("truncated.mcap"));

    // Nothing usable is an error that names the files.
    let bad = temp_dir("only-bad");
    std::fs::write(bad.join("garbage.mcap"), b"junk").unwrap();
    let err = Dataset::load(&[bad], Side::Base, &config()).unwrap_err().to_string();
    assert!(err.contains("garbage.mcap"), "{err}");
}

/// Rewrites `src` into `dst` with a `latent` stream at 10 Hz added (the sim collector records none).
fn with_latent(src: &Path, dst: &Path) {
    let episode = EpisodeReader::open(src).unwrap();
    let keys = Keys::new(&FalconConfig::default().robot).unwrap();
    let mut writer = EpisodeWriter::create(dst, &episode.meta).unwrap();
    let end = episode.messages.last().unwrap().log_time_ns;
    let mut latents = (0..).map(|i: u64| i * 100_000_000).take_while(|&t| t <= end).peekable();
    for m in &episode.messages {
        while latents.peek().is_some_and(|&t| t <= m.log_time_ns) {
            let t = latents.next().unwrap();
            let z = Latent {
                seq: t / 100_000_000,
                stamp_ns: t,
                task_id: "t2".into(),
                model_hash: "test".into(),
                h: vec![0.01; falcon_common::msg::LATENT_DIM],
                rho: vec![0.25; 4],
                progress: (t as f32 * 1e-9 / 10.0).min(1.0),
            };
            writer.write(&keys.latent(), MessageKind::Latent, t, &encode(&z).unwrap()).unwrap();
        }
        let kind = keys.kind_of(&m.topic).unwrap();
        writer.write(&m.topic, kind, m.log_time_ns, &m.payload).unwrap();
    }
    writer.finish().unwrap();
}

#[test]
fn latent_is_used_when_recorded_and_requested() {
    let c = collected();
    let dir = temp_dir("latent");
    let files = episode_files(std::slice::from_ref(&c.dir)).unwrap();
    with_latent(&files[0], &dir.join("a-with-latent.mcap"));
    std::fs::copy(&files[1], dir.join("b-without.mcap")).unwrap();

    let cfg = DatasetConfig { use_latent: true, ..config() };
    let (ds, report) = Dataset::load(std::slice::from_ref(&dir), Side::Base, &cfg).unwrap();
    assert!(report.skipped.is_empty(), "{report}");
    let l = falcon_common::msg::LATENT_DIM + 4 + 1;
    assert_eq!(ds.latent_dim(), Some(l));
    assert!(report.loaded[0].latent && !report.loaded[1].latent);
    assert!(report.loaded[0].skew.iter().any(|s| s.topic == "latent"));
    let all: Vec<usize> = (0..ds.len()).collect();
    let batch = ds.batch(&all, &mut rand::rngs::StdRng::seed_from_u64(0), false);
    assert_eq!(batch.latent_shape, Some([ds.len(), 2, l]));
    let z = batch.latent.as_ref().unwrap();
    assert_eq!(z.len(), ds.len() * 2 * l);
    for (row, &i) in all.iter().enumerate() {
        let has = ds.samples()[i].episode == 0;
        assert_eq!(batch.latent_mask[row], if has { 1.0 } else { 0.0 });
        let first = z[row * 2 * l];
        assert_eq!(first, if has { 0.01 } else { 0.0 });
    }

    // Not requested: ignored even where recorded.
    let (ds, _) = Dataset::load(&[dir], Side::Base, &config()).unwrap();
    assert_eq!(ds.latent_dim(), None);
    assert!(ds.batch(&[0], &mut rand::rngs::StdRng::seed_from_u64(0), true).latent.is_none());
}

#[test]
fn split_is_by_episode_deterministic_and_disjoint() {
    let a = split_episodes(20, 0.2, 7);
    assert_eq!(a, split_episodes(20, 0.2, 7));
    assert_eq!(a.val.len(), 4);
    assert_eq!(a.train.len(), 16);
    assert!(a.train.iter().all(|e| !a.val.contains(e)));
    assert_ne!(a, split_episodes(20, 0.2, 8));
    assert_eq!(split_episodes(1, 0.5, 0), Split { train: vec![0], val: vec![] });
    assert_eq!(split_episodes(3, 0.0, 0).val.len(), 0);
    assert_eq!(split_episodes(2, 0.1, 0).val.len(), 1);
}

fn lerobot_export_of(dir: &Path, name: &str) -> (PathBuf, lerobot::ExportReport) {
    let out = temp_dir(name).join("dataset");
    let options = lerobot::ExportOptions {
        dataset: config(),
        robot_type: "falcon_test".into(),
        instructions: [("t2".to_string(), "Close the drawer".to_string())].into(),
    };
    let report = lerobot::export(&[dir.to_path_buf()], &out, &options, None).unwrap();
    (out, report)
}

#[test]
fn an_exported_lerobot_dataset_imports_to_the_same_samples() {
    let c = collected();
    let (out, report) = lerobot_export_of(&c.dir, "lerobot-round-trip");
    assert!(report.skipped.is_empty(), "{:?}", report.skipped);
    assert_eq!(report.exported.len(), 2);
    let info = falcon_lerobot::Info::load(&out).unwrap();
    assert_eq!(info.fps, 10);
    assert_eq!(info.features["observation.state"].shape, vec![18]);
    assert_eq!(info.features["action"].shape, vec![15]);
    assert_eq!(info.features["observation.images.head"].shape, vec![32, 32, 3]);
    let ds = falcon_lerobot::LeRobotDataset::open(&out).unwrap();
    assert_eq!(ds.tasks.values().collect::<Vec<_>>(), vec!["Close the drawer"]);

    for side in [Side::Arm, Side::Base] {
        let (recorded, _) = Dataset::load(std::slice::from_ref(&c.dir), side, &config()).unwrap();
        let (imported, import_report) = Dataset::load(std::slice::from_ref(&out), side, &config()).unwrap();
        assert!(import_report.skipped.is_empty(), "{import_report}");
        assert_eq!(imported.episodes().len(), recorded.episodes().len(), "{}", side.name());
        for (r, i) in recorded.episodes().iter().zip(imported.episodes()) {
            // Both sides of the recordings tick together, so every tick is exported.
            assert_eq!(i.ticks(), r.ticks());
            let t0 = r.tick_ns[0];
            assert!(r.tick_ns.iter().zip(&i.tick_ns).all(|(a, b)| a - t0 == *b));
            assert_eq!(i.images, r.images);
            assert_eq!(i.proprio, r.proprio);
            assert_eq!(i.action, r.action);
            assert_eq!(i.runs, r.runs);
        }
        assert_eq!(imported.len(), recorded.len());
        assert_eq!(imported.stats(), recorded.stats());
        let picks: Vec<usize> = (0..recorded.len()).step_by(7).collect();
        let (b1, b2) = (
            recorded.batch(&picks, &mut rand::rngs::StdRng::seed_from_u64(3), true),
            imported.batch(&picks, &mut rand::rngs::StdRng::seed_from_u64(3), true),
        );
        assert_eq!((b1.images, b1.proprio, b1.actions), (b2.images, b2.proprio, b2.actions));
    }
    let _ = std::fs::remove_dir_all(out.parent().unwrap());
}

#[test]
fn a_lerobot_mapping_selects_features_and_bad_ones_are_refused_by_field() {
    let c = collected();
    let (out, _) = lerobot_export_of(&c.dir, "lerobot-mapping");
    // The arm's spaces by index, its cameras swapped, and images resized to 16 px.
    let mut mapping = lerobot::LeRobotMapping::falcon();
    mapping.arm.state =
        lerobot::Selection { feature: "observation.state".into(), names: None, indices: Some((0..10).collect()) };
    mapping.arm.cameras.insert("wrist".into(), "observation.images.body".into());
    let text = toml::to_string(&mapping).unwrap();
    let file = out.parent().unwrap().join("map.toml");
    std::fs::write(&file, &text).unwrap();
    let mapping = lerobot::LeRobotMapping::load(&file).unwrap();
    let cfg = DatasetConfig { lerobot_mapping: Some(mapping.clone()), image_size: Some(16), crop: None, ..config() };
    let (ds, _) = Dataset::load(std::slice::from_ref(&out), Side::Arm, &cfg).unwrap();
    let (recorded, _) = Dataset::load(std::slice::from_ref(&c.dir), Side::Arm, &config()).unwrap();
    assert_eq!(ds.image_side(), 16);
    let e = &ds.episodes()[0];
    assert_eq!(e.proprio, recorded.episodes()[0].proprio);
    assert_eq!(e.images[0], e.images[1], "wrist now reads the body camera");
    assert!(e.images[0].iter().all(|im| im.len() == 16 * 16 * 3));

    let refused = |edit: &dyn Fn(&mut lerobot::LeRobotMapping), expect: &str| {
        let mut m = mapping.clone();
        edit(&mut m);
        let cfg = DatasetConfig { lerobot_mapping: Some(m), ..config() };
        let e = format!("{:#}", Dataset::load(std::slice::from_ref(&out), Side::Arm, &cfg).unwrap_err());
        assert!(e.contains(expect), "expected `{expect}` in: {e}");
    };
    refused(&|m| m.arm.state.indices = Some(vec![0, 1]), "arm.state selects 2 values; the side needs 10");
    refused(&|m| m.arm.state.indices = Some(vec![40; 10]), "arm.state.indices: 40 is out of range");
    refused(
        &|m| m.arm.action.feature = "observation.velocity".into(),
        "arm.action.feature: the dataset has no feature `observation.velocity`",
    );
    refused(
        &|m| m.arm.action.names = Some(vec!["arm.q0".into(); 10]),
        "arm.action.names: `arm.q0` is not an element of `action`",
    );
    refused(
        &|m| {
            m.arm.cameras.remove("body");
        },
        "arm.cameras.body is not mapped",
    );
    refused(
        &|m| {
            m.arm.cameras.insert("body".into(), "action".into());
        },
        "arm.cameras.body: `action` is float32 data, not an image",
    );
    let bad = out.parent().unwrap().join("bad.toml");
    std::fs::write(&bad, format!("{text}\n[extra]\nx = 1\n")).unwrap();
    assert!(format!("{:#}", lerobot::LeRobotMapping::load(&bad).unwrap_err()).contains("extra"));
    let _ = std::fs::remove_dir_all(out.parent().unwrap());
}
