//! Every coordinator checkpoint shipped under `models/` loads with the CLIP it names and encodes one tick into
//! a `z_t` the wire accepts, and the shipped CLIP folder loads: a stale checkpoint or a loader change fails
//! the tests instead of the demo.

use std::path::{Path, PathBuf};

use falcon_common::msg::{ArmState, BaseState, Camera, CameraFrame, Latent, Pose};
use falcon_coordinator::clip_encoder::ClipCoordinator;
use falcon_coordinator::model::checkpoint::META_FILE;
use falcon_coordinator::{CoordinatorObservation, LatentEncoder};
use falcon_tasks::Task;

fn models_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../models")
}

fn coordinator_dirs(root: &Path) -> Vec<PathBuf> {
    let mut found = Vec::new();
    let mut pending = vec![root.to_path_buf()];
    while let Some(dir) = pending.pop() {
        for entry in std::fs::read_dir(&dir).unwrap_or_else(|e| panic!("cannot list {}: {e}", dir.display())) {
            let path = entry.unwrap().path();
            if path.is_dir() {
                pending.push(path);
            } else if path.file_name().is_some_and(|n| n == META_FILE) {
                found.push(dir.clone());
            }
        }
    }
    found.sort();
    found
}

fn frame(camera: Camera, side: u32) -> CameraFrame {
    CameraFrame { camera, seq: 1, stamp_ns: 1, width: side, height: side, rgb8: vec![128; (side * side * 3) as usize] }
}

#[test]
fn the_shipped_clip_embeds_frames_and_prompts() {
    let clip =
        falcon_coordinator::model::frozen_clip::FrozenClip::load(&models_dir().join("clip"), &candle_core::Device::Cpu)
            .expect("models/clip loads");
    let f = frame(Camera::Body, 64);
    let image = clip.image_embeddings(&[(f.rgb8.as_slice(), 64, 64)]).unwrap();
    assert_eq!(image.dims(), [1, clip.dim()]);
    let text = clip.text_embeddings(&["the robot is walking towards the cabinet"]).unwrap();
    let norm: f32 = text[0].iter().map(|v| v * v).sum::<f32>().sqrt();
    assert!((norm - 1.0).abs() < 1e-4, "unit text embedding: {norm}");
    assert!(clip.logit_scale().unwrap() > 1.0);
}

#[test]
fn every_shipped_coordinator_encodes_a_tick() {
    let dirs = coordinator_dirs(&models_dir());
    // None ships yet (models/README.md); each one that does must load and encode.
    eprintln!("{} coordinator checkpoint(s) under {}", dirs.len(), models_dir().display());
    for dir in dirs {
        let meta: serde_json::Value = serde_json::from_slice(&std::fs::read(dir.join(META_FILE)).unwrap()).unwrap();
        let task = Task::load(meta["task"]["id"].as_str().unwrap()).unwrap();
        let mut encoder = ClipCoordinator::load(&dir, &task).unwrap_or_else(|e| panic!("{}: {e:#}", dir.display()));
        let obs = CoordinatorObservation {
            stamp_ns: 1,
            wrist: frame(Camera::Wrist, 64),
            body: frame(Camera::Body, 64),
            head: frame(Camera::Head, 64),
            arm: ArmState { seq: 1, stamp_ns: 1, ee_pose: Pose::IDENTITY, joint_positions: [0.0; 6], gripper: 0.0 },
            base: BaseState {
                seq: 1,
                stamp_ns: 1,
                velocity: [0.0; 3],
                pitch: 0.0,
                height: 0.3,
                projected_gravity: [0.0, 0.0, -1.0],
                angular_velocity: [0.0; 3],
                joint_positions: [0.0; 12],
                joint_velocities: [0.0; 12],
            },
        };
        let parts = encoder.encode(&obs).unwrap();
        let z = Latent {
            seq: 1,
            stamp_ns: 1,
            task_id: encoder.task_id(),
            model_hash: encoder.model_hash(),
            h: parts.h,
            rho: parts.rho,
            progress: parts.progress,
        };
        z.validate().unwrap_or_else(|e| panic!("{}: {e}", dir.display()));
        eprintln!("{}: z_t of {} phases, p = {:.3}", dir.display(), z.rho.len(), z.progress);
    }
}
