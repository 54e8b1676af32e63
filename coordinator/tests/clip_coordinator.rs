//! The shipped encoder end to end on random weights: a CLIP folder and a coordinator checkpoint written to
//! disk, loaded by `ClipCoordinator`, one tick of three cameras and both states encoded into a `z_t` that the
//! wire accepts; and every refusal names what is wrong (task, CLIP digest, tampered weights, a policy folder).

use std::path::{Path, PathBuf};

use candle_core::{DType, Device};
use candle_nn::{VarBuilder, VarMap};
use falcon_clip::{ClipConfig, ClipModel, ClipTextConfig};
use falcon_common::msg::{ArmState, BaseState, Camera, CameraFrame, Latent, Pose};
use falcon_coordinator::clip_encoder::ClipCoordinator;
use falcon_coordinator::model::checkpoint::{init_adapter, ClipReference, CoordinatorMeta, TaskPrompts};
use falcon_coordinator::model::frozen_clip::FrozenClip;
use falcon_coordinator::model::{CoordinatorCheckpoint, CoordinatorConfig};
use falcon_coordinator::{CoordinatorObservation, LatentEncoder};
use falcon_policy::checkpoint::TrainingRecord;
use falcon_policy::dataset::Normalizer;
use falcon_tasks::Task;

struct TempDir(PathBuf);

impl TempDir {
    fn new(name: &str) -> Self {
        let dir = std::env::temp_dir().join(format!("falcon-coord-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        Self(dir)
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// A small CLIP with the OpenAI vocabulary (the real tokenizer's ids must fit).
fn small_clip() -> ClipConfig {
    let mut cfg = ClipConfig::tiny();
    cfg.text = ClipTextConfig { vocab_size: 49408, max_position_embeddings: 32, ..cfg.text };
    cfg
}

fn write_clip(dir: &Path) {
    let cfg = small_clip();
    let varmap = VarMap::new();
    ClipModel::new(VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu), &cfg).unwrap();
    falcon_clip::save_model_folder(dir, &cfg, &varmap).unwrap();
}

/// A coordinator checkpoint for `task` over the CLIP in `clip_dir`, with freshly initialised adapter weights.
fn write_checkpoint(dir: &Path, clip_dir: &Path, task: &Task) -> String {
    let clip = FrozenClip::load(clip_dir, &Device::Cpu).unwrap();
    let mut config = CoordinatorConfig::default();
    config.adapter.clip_dim = clip.dim();
    let (varmap, _) = init_adapter(&config, &Device::Cpu).unwrap();
    let weights = varmap.data().lock().unwrap().iter().map(|(k, v)| (k.clone(), v.as_tensor().clone())).collect();
    let stats = Normalizer { min: vec![-1.0; 18], max: vec![1.0; 18] };
    let meta = CoordinatorMeta {
        kind: String::new(),
        format: 0,
        config,
        task: TaskPrompts::of(task),
        clip: ClipReference {
            path: PathBuf::from("../clip"),
            weights_sha256: clip.weights_sha256.clone(),
            logit_scale: clip.logit_scale().unwrap(),
        },
        proprio_stats: stats,
        training: TrainingRecord::default(),
        weights_sha256: String::new(),
    };
    CoordinatorCheckpoint::save(dir, meta, &weights).unwrap()
}

fn frame(camera: Camera, shade: u8) -> CameraFrame {
    let (w, h) = (40u32, 30u32);
    let rgb8 = (0..w * h * 3).map(|i| shade.wrapping_add((i % 251) as u8)).collect();
    CameraFrame { camera, seq: 1, stamp_ns: 1, width: w, height: h, rgb8 }
}

fn observation() -> CoordinatorObservation {
    CoordinatorObservation {
        stamp_ns: 10,
        wrist: frame(Camera::Wrist, 10),
        body: frame(Camera::Body, 90),
        head: frame(Camera::Head, 170),
        arm: ArmState { seq: 1, stamp_ns: 1, ee_pose: Pose::IDENTITY, joint_positions: [0.1; 6], gripper: 0.02 },
        base: BaseState {
            seq: 1,
            stamp_ns: 1,
            velocity: [0.2, 0.0, 0.0],
            pitch: 0.0,
            height: 0.3,
            projected_gravity: [0.0, 0.0, -1.0],
            angular_velocity: [0.0; 3],
            joint_positions: [0.0; 12],
            joint_velocities: [0.0; 12],
        },
    }
}

#[test]
fn a_checkpoint_on_disk_encodes_a_tick_into_a_valid_z_t() {
    let tmp = TempDir::new("encode");
    let task = Task::load("t1").unwrap();
    write_clip(&tmp.0.join("clip"));
    let hash = write_checkpoint(&tmp.0.join("coordinator"), &tmp.0.join("clip"), &task);
    let mut encoder = ClipCoordinator::load(&tmp.0.join("coordinator"), &task).unwrap();
    assert_eq!(encoder.model_hash(), hash);
    assert_eq!(encoder.task_id(), "t1");
    let parts = encoder.encode(&observation()).unwrap();
    assert_eq!(parts.h.len(), 512);
    assert_eq!(parts.rho.len(), task.phases.len());
    let z = Latent {
        seq: 1,
        stamp_ns: 10,
        task_id: encoder.task_id(),
        model_hash: encoder.model_hash(),
        h: parts.h.clone(),
        rho: parts.rho.clone(),
        progress: parts.progress,
    };
    z.validate().unwrap();
    // Deterministic, and the inputs matter: another body view changes h_t.
    assert_eq!(encoder.encode(&observation()).unwrap(), parts);
    let mut other = observation();
    other.body = frame(Camera::Body, 3);
    assert_ne!(encoder.encode(&other).unwrap().h, parts.h);
}

#[test]
fn refusals_name_the_task_the_clip_the_weights_and_the_kind() {
    let tmp = TempDir::new("refuse");
    let t1 = Task::load("t1").unwrap();
    write_clip(&tmp.0.join("clip"));
    let dir = tmp.0.join("coordinator");
    write_checkpoint(&dir, &tmp.0.join("clip"), &t1);
    let err = |r: anyhow::Result<ClipCoordinator>| format!("{:#}", r.err().expect("refused"));

    let wrong_task = err(ClipCoordinator::load(&dir, &Task::load("t2").unwrap()));
    assert!(wrong_task.contains("trained for task `t1`"), "{wrong_task}");

    let mut reworded = t1.clone();
    reworded.phases[1].done = "the drawer is open wide".into();
    let prompts = err(ClipCoordinator::load(&dir, &reworded));
    assert!(prompts.contains("prompts differ"), "{prompts}");

    // Another CLIP in the folder the checkpoint names.
    write_clip(&tmp.0.join("clip"));
    let clip = err(ClipCoordinator::load(&dir, &t1));
    assert!(clip.contains("trained on CLIP weights"), "{clip}");

    write_checkpoint(&dir, &tmp.0.join("clip"), &t1);
    let weights = dir.join("model.safetensors");
    let mut bytes = std::fs::read(&weights).unwrap();
    let last = bytes.len() - 1;
    bytes[last] ^= 0x55;
    std::fs::write(&weights, bytes).unwrap();
    let tampered = err(ClipCoordinator::load(&dir, &t1));
    assert!(tampered.contains("does not match `weights_sha256`"), "{tampered}");

    let policy = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/no-zt/t1/arm");
    let kind = err(ClipCoordinator::load(&policy, &t1));
    assert!(kind.contains("is a policy checkpoint"), "{kind}");
}
