//! `falcon train` on two short recorded episodes with a random small CLIP: three checkpoints, each loadable
//! only by its own program and tied together by the coordinator's hash; a resumed run ends where an
//! uninterrupted one does; the ablation switches, the arm's encoder channels, its `z_t` dropout and its scene
//! auxiliary loss reach training.

use std::path::{Path, PathBuf};

use candle_core::{DType, Device};
use candle_nn::{VarBuilder, VarMap};
use falcon_common::config::FalconConfig;
use falcon_coordinator::clip_encoder::ClipCoordinator;
use falcon_coordinator::model::config::AdapterConfig;
use falcon_coordinator::model::{CoordinatorCheckpoint, CoordinatorConfig};
use falcon_policy::checkpoint::Checkpoint;
use falcon_policy::dataset::DatasetConfig;
use falcon_policy::train::TrainConfig;
use falcon_record::EpisodeMeta;
use falcon_sim::task::TaskDef;
use falcon_train::{ArmSceneAux, JointJob, SceneStart};

struct Fixture {
    dir: PathBuf,
    task: TaskDef,
}

impl Fixture {
    fn new(name: &str) -> Self {
        Self::of_task(name, "t2")
    }

    fn of_task(name: &str, task: &str) -> Self {
        let dir = std::env::temp_dir().join(format!("falcon-joint-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let mut task = TaskDef::load(task).unwrap();
        task.time_limit_s = 2.0;
        falcon_sim::collect::collect(&task, "center", 2, 0, &dir.join("episodes"), 32, &FalconConfig::default())
            .unwrap();
        let mut cfg = falcon_clip::ClipConfig::tiny();
        cfg.text = falcon_clip::ClipTextConfig { vocab_size: 49408, max_position_embeddings: 32, ..cfg.text };
        let varmap = VarMap::new();
        falcon_clip::ClipModel::new(VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu), &cfg).unwrap();
        falcon_clip::save_model_folder(&dir.join("clip"), &cfg, &varmap).unwrap();
        Self { dir, task }
    }

    fn job(&self, out: &str, steps: usize) -> JointJob {
        let mut coordinator = CoordinatorConfig::default();
        coordinator.adapter = AdapterConfig {
            clip_dim: falcon_clip::ClipConfig::tiny().projection_dim,
            d_model: 16,
            layers: 1,
            heads: 2,
            ff_dim: 16,
            proprio_hidden: 16,
            ..coordinator.adapter
        };
        let dataset = DatasetConfig { val_fraction: 0.5, ..DatasetConfig::default() };
        JointJob {
            task: (*self.task).clone(),
            data: vec![self.dir.join("episodes")],
            arm_only_data: Vec::new(),
            out: self.dir.join(out),
            clip: self.dir.join("clip"),
            train: TrainConfig {
                steps,
                batch_size: 4,
                warmup_steps: 1,
                val_every: 2,
                val_batches: 1,
                checkpoint_every: 2,
                ..TrainConfig::default()
            },
            arm_dataset: dataset.clone(),
            base_dataset: dataset,
            policy: falcon_policy::model::tiny_config(),
            arm_vision_channels: None,
            arm_latent_dropout: 0.0,
            arm_latent_dropout_keeps_phase: false,
            arm_scene_aux: None,
            coordinator,
            resume: false,
            stop_after: None,
            progress: false,
            command: "train/tests/joint.rs".into(),
        }
    }
}

impl Drop for Fixture {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

fn weights(dir: &Path) -> Vec<u8> {
    std::fs::read(dir.join("model.safetensors")).unwrap()
}

#[test]
fn three_checkpoints_each_for_its_own_program_tied_by_the_coordinator_hash() {
    let f = Fixture::new("three");
    let summary = falcon_train::train(&f.job("out", 4)).unwrap();
    assert!(summary.last.arm.is_finite() && summary.last.base.is_finite() && summary.last.coord.is_finite());
    assert!(f.dir.join("out/loss.png").is_file() && f.dir.join("out/loss.csv").is_file());
    let out = f.dir.join("out");
    let coordinator = CoordinatorCheckpoint::load(&out.join("coordinator"), &Device::Cpu).unwrap();
    assert_eq!(coordinator.hash, summary.coordinator_hash);
    assert_eq!(coordinator.meta.task.id, "t2");
    assert_eq!(coordinator.meta.clip.path, PathBuf::from("../../clip"), "relative to the checkpoint");
    for side in ["arm", "base"] {
        let policy = Checkpoint::load(&out.join(side), &Device::Cpu).unwrap();
        assert_eq!(policy.meta.coordinator_hash.as_deref(), Some(summary.coordinator_hash.as_str()), "{side}");
        assert_eq!(policy.meta.policy.latent_dim, 512 + f.task.phases.len() + 1, "{side}");
        // The coordinator's loader refuses a policy directory, and the reverse.
        let err = CoordinatorCheckpoint::load(&out.join(side), &Device::Cpu).err().unwrap().to_string();
        assert!(err.contains("policy checkpoint"), "{err}");
    }
    let err = Checkpoint::load(&out.join("coordinator"), &Device::Cpu).err().unwrap().to_string();
    assert!(err.contains("policy checkpoint"), "{err}");
    // The running coordinator loads it for its task.
    ClipCoordinator::load(&out.join("coordinator"), &f.task).unwrap();
    // And it computes, from the recorded frames and states, the z_t the policies were trained on.
    let dataset = f.job("out", 4).arm_dataset;
    let replay = falcon_train::replay::replay_latents(
        &out.join("coordinator"),
        &f.task,
        &[f.dir.join("episodes")],
        &dataset,
        &dataset,
    )
    .unwrap();
    assert_eq!(replay.episodes.len(), 2);
    assert!(replay.episodes.iter().all(|e| e.ticks > 10 && e.h_rms > 0.01), "{replay}");
    assert!(replay.h_max() < 1e-4 && replay.rho_max() < 1e-4 && replay.progress_max() < 1e-4, "{replay}");
    assert_eq!(replay.proprio_stats_max_diff, 0.0, "{replay}");
}

#[test]
fn a_resumed_run_ends_where_an_uninterrupted_one_does_and_ablations_reach_the_checkpoint() {
    let f = Fixture::new("resume");
    falcon_train::train(&f.job("whole", 4)).unwrap();
    let mut first = f.job("parts", 4);
    first.stop_after = Some(2);
    falcon_train::train(&first).unwrap();
    let mut rest = f.job("parts", 4);
    rest.resume = true;
    let summary = falcon_train::train(&rest).unwrap();
    assert_eq!(summary.steps, 4);
    for part in ["coordinator", "arm", "base"] {
        assert!(weights(&f.dir.join("whole").join(part)) == weights(&f.dir.join("parts").join(part)), "{part} differs");
    }
    let mut ablation = f.job("ablation", 2);
    ablation.coordinator.phase.enabled = false;
    ablation.coordinator.contrastive.weight = 0.0;
    // And the arm's own image encoder.
    ablation.arm_vision_channels = Some(vec![8, 8, 8]);
    falcon_train::train(&ablation).unwrap();
    let meta = CoordinatorCheckpoint::load(&f.dir.join("ablation/coordinator"), &Device::Cpu).unwrap().meta;
    assert!(!meta.config.phase.enabled && meta.config.contrastive.weight == 0.0);
    let channels = |side: &str| {
        Checkpoint::load(&f.dir.join("ablation").join(side), &Device::Cpu).unwrap().meta.policy.vision.channels
    };
    assert_eq!((channels("arm"), channels("base")), (vec![8, 8, 8], vec![8, 8]));
    // Another seed must not resume this run, nor another share of the arm's z_t dropout.
    let mut other = f.job("parts", 6);
    other.resume = true;
    other.train.seed = 9;
    let err = falcon_train::train(&other).err().unwrap().to_string();
    assert!(err.contains("cannot resume"), "{err}");
    let mut dropout = f.job("parts", 6);
    dropout.resume = true;
    dropout.arm_latent_dropout = 0.5;
    let err = falcon_train::train(&dropout).err().unwrap().to_string();
    assert!(err.contains("cannot resume"), "{err}");
    // With dropout the arm trains to another end; a share of 1 (never a z_t) is refused by name.
    dropout.resume = false;
    dropout.out = f.dir.join("dropout");
    dropout.train.steps = 4;
    falcon_train::train(&dropout).unwrap();
    assert!(weights(&f.dir.join("dropout/arm")) != weights(&f.dir.join("whole/arm")));
    // Dropping h_t alone (the phase belief kept) trains to yet another end.
    let mut head_only = dropout.clone();
    head_only.out = f.dir.join("head-only");
    head_only.arm_latent_dropout_keeps_phase = true;
    falcon_train::train(&head_only).unwrap();
    assert!(weights(&f.dir.join("head-only/arm")) != weights(&f.dir.join("dropout/arm")));
    head_only.arm_latent_dropout = 0.0;
    let err = falcon_train::train(&head_only).err().unwrap().to_string();
    assert!(err.contains("arm_latent_dropout_keeps_phase"), "{err}");
    dropout.arm_latent_dropout = 1.0;
    let err = falcon_train::train(&dropout).err().unwrap().to_string();
    assert!(err.contains("arm_latent_dropout"), "{err}");
}

#[test]
fn arm_only_episodes_train_the_arm_but_not_the_base() {
    let f = Fixture::new("arm-only");
    let mut files: Vec<PathBuf> =
        std::fs::read_dir(f.dir.join("episodes")).unwrap().map(|e| e.unwrap().path()).collect();
    files.sort();
    assert_eq!(files.len(), 2);
    let mut job = f.job("out", 2);
    job.arm_dataset.val_fraction = 0.0;
    job.base_dataset.val_fraction = 0.0;
    job.data = vec![files[0].clone()];
    job.arm_only_data = vec![files[1].clone()];
    let summary = falcon_train::train(&job).unwrap();
    assert!(summary.last.arm.is_finite() && summary.last.base.is_finite() && summary.last.base > 0.0);
    // Both sides' samples of both episodes pair up; only the base's loss leaves the arm-only one out.
    let (mut all, mut arm_only) = (f.job("all", 2), f.job("none", 2));
    all.arm_dataset.val_fraction = 0.0;
    all.base_dataset.val_fraction = 0.0;
    assert_eq!(falcon_train::train(&all).unwrap().samples, summary.samples);
    arm_only.data = Vec::new();
    arm_only.arm_only_data = vec![f.dir.join("episodes")];
    let err = format!("{:#}", falcon_train::train(&arm_only).unwrap_err());
    assert!(err.contains("arm-only"), "{err}");
}

/// The episode's start as the simulator draws it from the recording's task, region and seed.
fn scene_start(meta: &EpisodeMeta) -> anyhow::Result<SceneStart> {
    let spec = falcon_sim::sim::EpisodeSpec {
        task: TaskDef::load(&meta.task_id)?,
        region: meta.region.clone(),
        seed: meta.seed,
    };
    let world = falcon_sim::sim::SimWorld::new(&spec, Default::default())?;
    Ok(SceneStart { toy_xy: [world.toy.position.x, world.toy.position.y], drawer_opening: world.cabinet.top().opening })
}

fn no_start(_: &EpisodeMeta) -> anyhow::Result<SceneStart> {
    anyhow::bail!("not a simulator episode")
}

#[test]
fn the_scene_aux_loss_trains_the_arm_alone_and_is_left_out_of_its_checkpoint() {
    let f = Fixture::of_task("scene-aux", "t1");
    falcon_train::train(&f.job("plain", 2)).unwrap();
    let mut job = f.job("aux", 2);
    job.arm_scene_aux = Some(ArmSceneAux { weight: 0.5, scene_start });
    falcon_train::train(&job).unwrap();
    let out = |run: &str, part: &str| f.dir.join(run).join(part);
    // It moves the arm's weights (its gradient reaches the image encoders). The term does not read z_t, so it
    // reaches the adapter only through the arm's changed weights, a step later, and the base a step after
    // that: after two steps the base is the plain run's, bit for bit (the same batches and noise).
    assert!(weights(&out("aux", "arm")) != weights(&out("plain", "arm")));
    assert!(weights(&out("aux", "base")) == weights(&out("plain", "base")));
    let names = |run: &str| {
        let mut n: Vec<String> =
            candle_core::safetensors::load(out(run, "arm").join("model.safetensors"), &Device::Cpu)
                .unwrap()
                .into_keys()
                .collect();
        n.sort();
        n
    };
    assert_eq!(names("aux"), names("plain"), "the read-out head is not part of the arm");
    let csv = std::fs::read_to_string(out("aux", "loss.csv")).unwrap();
    let header: Vec<&str> = csv.lines().next().unwrap().split(',').collect();
    let column = header.iter().position(|h| *h == "scene_aux").unwrap();
    let last: f32 = csv.lines().last().unwrap().split(',').nth(column).unwrap().parse().unwrap();
    assert!(last.is_finite() && last > 0.0, "{csv}");
    // Resuming with another weight is refused; so are an episode whose start cannot be rebuilt, naming the
    // file, and a task whose start draws nothing to read out.
    job.resume = true;
    job.train.steps = 4;
    job.arm_scene_aux = Some(ArmSceneAux { weight: 0.25, scene_start });
    let err = falcon_train::train(&job).err().unwrap().to_string();
    assert!(err.contains("cannot resume"), "{err}");
    job.resume = false;
    job.arm_scene_aux = Some(ArmSceneAux { weight: 0.5, scene_start: no_start });
    let err = format!("{:#}", falcon_train::train(&job).err().unwrap());
    assert!(err.contains(".mcap") && err.contains("not a simulator episode"), "{err}");
    // Task 2 starts with the toy in hand and the drawer's opening drawn: that is what it reads out.
    let t2 = Fixture::new("scene-aux-t2");
    let mut drawer = t2.job("aux", 2);
    drawer.arm_scene_aux = Some(ArmSceneAux { weight: 0.5, scene_start });
    falcon_train::train(&drawer).unwrap();
    drawer.task.start.drawer_opening = [0.2, 0.2];
    drawer.out = t2.dir.join("fixed");
    let err = format!("{:#}", falcon_train::train(&drawer).err().unwrap());
    assert!(err.contains("draws nothing"), "{err}");
}
