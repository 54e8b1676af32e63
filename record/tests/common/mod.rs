//! Messages and paths shared by the record tests.
#![allow(dead_code)]

use std::path::PathBuf;

use falcon_common::msg::{BaseState, Camera, CameraFrame, ClockTick, EpisodeControl, Latent, LATENT_DIM, LEG_JOINTS};

/// A fresh, empty directory under the system temp dir, unique per test and process.
pub fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("falcon-record-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

pub fn base_state(seq: u64) -> BaseState {
    let f = seq as f32 * 1e-3;
    BaseState {
        seq,
        stamp_ns: seq * 1_000_000,
        velocity: [0.1 + f, 0.0, -0.2],
        pitch: 0.05,
        height: 0.3,
        projected_gravity: [0.0, 0.0, -1.0],
        angular_velocity: [0.0, f, 0.0],
        joint_positions: [0.2 + f; LEG_JOINTS],
        joint_velocities: [0.0; LEG_JOINTS],
    }
}

pub fn latent(seq: u64) -> Latent {
    Latent {
        seq,
        stamp_ns: seq * 100_000_000,
        task_id: "t1".into(),
        model_hash: "abc123".into(),
        h: (0..LATENT_DIM).map(|i| ((i as f32 + seq as f32) * 0.01).sin()).collect(),
        rho: vec![0.25, 0.75],
        progress: (seq as f32 / 100.0).min(1.0),
    }
}

pub fn frame(seq: u64, side: u32) -> CameraFrame {
    // A smooth gradient with a little noise: compresses like a real image, not like zeros.
    let mut rgb8 = Vec::with_capacity((side * side * 3) as usize);
    let mut noise = seq as u32 | 1;
    for y in 0..side {
        for x in 0..side {
            noise ^= noise << 13;
            noise ^= noise >> 17;
            noise ^= noise << 5;
            let n = (noise & 7) as u8;
            rgb8.extend_from_slice(&[
                (x as u8).wrapping_add(n),
                (y as u8).wrapping_add(n),
                (seq as u8).wrapping_add(n),
            ]);
        }
    }
    CameraFrame { camera: Camera::Wrist, seq, stamp_ns: seq, width: side, height: side, rgb8 }
}

pub fn tick(step: u64) -> ClockTick {
    ClockTick { sim_time_ns: step * 10_000_000, step }
}

pub fn reset(episode_id: u64) -> EpisodeControl {
    EpisodeControl::Reset { episode_id, task_id: "t1".into(), seed: 42, region: "kitchen".into() }
}

pub fn result(episode_id: u64) -> EpisodeControl {
    EpisodeControl::Result { episode_id, success: true, reason: "done".into(), stages: vec![], duration_s: 1.5 }
}
