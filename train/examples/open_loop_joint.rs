//! Open-loop check of a jointly trained arm on recorded episodes, `z_t` computed as training did: for every
//! tick of the first episodes of each split, where the sampled chunk's last executed action puts the tool
//! next to where the recording put it. Tells a policy that never learned to use what it sees (wrong on the
//! training episodes too) from one that meets other inputs when deployed.
//!
//! `cargo run --release -p falcon-train --example open_loop_joint -- TASK RUN_DIR EPISODES_PER_SPLIT
//! --data DIR... [--arm-only DIR...] [--mirror CAMERA]` (the sets in training's order, so the split is
//! training's); prints CSV `split,episode,tick,pred_x,pred_y,pred_z,rec_x,rec_y,rec_z,gripper_rec`.
//! `--mirror wrist` (or `body`) flips that camera's images left to right before the arm sees them: a policy
//! that places the tool by what the camera shows then moves it to the mirrored side, one that ignores the
//! camera does not move.

use std::path::PathBuf;

use candle_core::{Device, Tensor};
use falcon_common::msg::Camera;
use falcon_coordinator::model::config::PROPRIO_DIM;
use falcon_coordinator::model::frozen_clip::FrozenClip;
use falcon_coordinator::model::CoordinatorCheckpoint;
use falcon_policy::train::to_policy_batch;
use falcon_policy::Checkpoint;
use falcon_tasks::Task;
use falcon_train::joint_data::JointData;
use rand::SeedableRng;

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    anyhow::ensure!(args.len() >= 5, "usage: open_loop_joint TASK RUN_DIR EPISODES --data DIR... [--arm-only DIR...]");
    let task = Task::load(&args[0])?;
    let run = PathBuf::from(&args[1]);
    let per_split: usize = args[2].parse()?;
    let (mut data_dirs, mut arm_only, mut into_arm_only) = (Vec::new(), Vec::new(), false);
    let mut mirror = None;
    let mut words = args[3..].iter();
    while let Some(a) = words.next() {
        match a.as_str() {
            "--data" => into_arm_only = false,
            "--arm-only" => into_arm_only = true,
            "--mirror" => {
                let name = words.next().map(String::as_str).unwrap_or_default();
                let camera = Camera::parse(name);
                mirror = Some(camera.ok_or_else(|| anyhow::anyhow!("--mirror {name:?}: wrist, body or head"))?);
            }
            dir if into_arm_only => arm_only.push(PathBuf::from(dir)),
            dir => data_dirs.push(PathBuf::from(dir)),
        }
    }
    let device = Device::Cpu;
    let coordinator = CoordinatorCheckpoint::load(&run.join("coordinator"), &device)?;
    let arm = Checkpoint::load(&run.join("arm"), &device)?;
    let base = Checkpoint::load(&run.join("base"), &device)?;
    let meta = &coordinator.meta;
    let clip = FrozenClip::load(&coordinator.clip_dir(), &device)?;
    let (head, instruction) =
        falcon_train::joint::phase_head_and_instruction(&clip, &meta.config.phase, &task, &device)?;
    let (mut data, _) =
        JointData::load(&data_dirs, &arm_only, &arm.meta.dataset, &base.meta.dataset, &clip, &head, true)?;
    data.arm.set_stats(arm.meta.stats.clone())?;
    let p = data.clip_dim;
    let cfg = &arm.meta.policy;
    let last = cfg.obs_horizon - 1 + cfg.n_action_steps - 1;
    let mut rng = rand::rngs::StdRng::seed_from_u64(0);
    println!("split,episode,tick,pred_x,pred_y,pred_z,rec_x,rec_y,rec_z,gripper_rec");
    let split = data.arm.split().clone();
    for (name, episodes) in [("train", &split.train), ("val", &split.val)] {
        for &e in episodes.iter().take(per_split) {
            for i in 0..data.arm.samples().len() {
                if data.arm.samples()[i].episode != e {
                    continue;
                }
                let (obs, _) = data.arm.sample_ticks(i);
                // z_t over the window as training computed it (checkpoint's proprioception bounds).
                let mut z = Vec::new();
                for &k in &obs {
                    let tick = data.coordinator_tick(e, k);
                    let mut proprio = tick.proprio.to_vec();
                    meta.proprio_stats.normalize(&mut proprio);
                    let views = Tensor::from_slice(tick.views, (1, 3, p), &device)?;
                    let proprio = Tensor::from_vec(proprio, (1, PROPRIO_DIM), &device)?;
                    z.extend(
                        coordinator.adapter.forward(&views, &proprio, &instruction)?.flatten_all()?.to_vec1::<f32>()?,
                    );
                    z.extend_from_slice(tick.phase);
                }
                let width = z.len() / obs.len();
                let mut batch = data.arm.batch(&[i], &mut rng, false);
                if let Some(camera) = mirror {
                    anyhow::ensure!(batch.mirror(camera), "the arm has no {} camera", camera.name());
                }
                let mut pb = to_policy_batch(&batch, &device)?;
                pb.obs.latent = Some(Tensor::from_vec(z, (1, obs.len(), width), &device)?);
                let chunk = arm.model.sample(&pb.obs, &mut rng)?;
                let mut pred: Vec<f32> = chunk.squeeze(0)?.get(last)?.to_vec1()?;
                arm.meta.stats.action.unnormalize(&mut pred);
                let a = cfg.action_dim;
                let mut rec = batch.actions[last * a..(last + 1) * a].to_vec();
                arm.meta.stats.action.unnormalize(&mut rec);
                println!(
                    "{name},{e},{},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4}",
                    obs[obs.len() - 1],
                    pred[0],
                    pred[1],
                    pred[2],
                    rec[0],
                    rec[1],
                    rec[2],
                    rec[a - 1]
                );
            }
        }
    }
    Ok(())
}
