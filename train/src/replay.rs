//! Replays recorded episodes through both roads to `z_t` and measures how far apart they land: the road the
//! joint training took (the cached CLIP features, proprioception and phase head of [`JointData`], then the
//! trained adapter) and the road the running coordinator takes ([`ClipCoordinator::encode`] on each tick's
//! latest recorded frames and states). A policy conditioned on `z_t` only acts as trained when the two agree.

use std::path::{Path, PathBuf};

use anyhow::Context;
use candle_core::{Device, Tensor};
use falcon_common::codec::WireMessage;
use falcon_common::msg::{ArmState, BaseState, Camera, CameraFrame};
use falcon_coordinator::clip_encoder::ClipCoordinator;
use falcon_coordinator::model::config::PROPRIO_DIM;
use falcon_coordinator::model::frozen_clip::FrozenClip;
use falcon_coordinator::model::CoordinatorCheckpoint;
use falcon_coordinator::{CoordinatorObservation, LatentEncoder};
use falcon_policy::dataset::DatasetConfig;
use falcon_record::{Episode, EpisodeReader};
use falcon_tasks::Task;

use crate::joint::phase_head_and_instruction;
use crate::joint_data::JointData;

/// How far the running coordinator's `z_t` is from the training one over one episode.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeDrift {
    pub path: PathBuf,
    pub ticks: usize,
    /// Largest `|h_deploy - h_train|` over every value of every tick.
    pub h_max: f32,
    /// Root mean square of `h_train`, the scale `h_max` compares with.
    pub h_rms: f32,
    pub rho_max: f32,
    pub progress_max: f32,
    /// The arm tick with the largest `h` difference.
    pub worst_tick: usize,
}

#[derive(Debug, Clone)]
pub struct ReplayReport {
    pub episodes: Vec<EpisodeDrift>,
    /// Largest difference between the proprioception bounds stored in the checkpoint and those the training
    /// path fits on these episodes (0 when they are the training episodes).
    pub proprio_stats_max_diff: f32,
}

impl ReplayReport {
    pub fn h_max(&self) -> f32 {
        self.episodes.iter().map(|e| e.h_max).fold(0.0, f32::max)
    }

    pub fn rho_max(&self) -> f32 {
        self.episodes.iter().map(|e| e.rho_max).fold(0.0, f32::max)
    }

    pub fn progress_max(&self) -> f32 {
        self.episodes.iter().map(|e| e.progress_max).fold(0.0, f32::max)
    }
}

impl std::fmt::Display for ReplayReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(f, "| episode | ticks | max abs h (rms h) | max abs rho | max abs p | worst tick |")?;
        writeln!(f, "|---|---|---|---|---|---|")?;
        for e in &self.episodes {
            let name = e.path.file_name().map_or_else(|| e.path.display().to_string(), |n| n.to_string_lossy().into());
            writeln!(
                f,
                "| {name} | {} | {:.2e} ({:.3}) | {:.2e} | {:.2e} | {} |",
                e.ticks, e.h_max, e.h_rms, e.rho_max, e.progress_max, e.worst_tick
            )?;
        }
        writeln!(
            f,
            "over {} episodes: max abs h {:.2e}, rho {:.2e}, p {:.2e}; proprioception bounds differ by {:.2e}",
            self.episodes.len(),
            self.h_max(),
            self.rho_max(),
            self.progress_max(),
            self.proprio_stats_max_diff
        )
    }
}

/// The latest message at or before `t` of a time-sorted stream.
fn latest_at<T: Clone>(stream: &[(u64, T)], t: u64) -> Option<T> {
    let n = stream.partition_point(|(time, _)| *time <= t);
    n.checked_sub(1).map(|i| stream[i].1.clone())
}

/// Every decoded message of `topic` (below `falcon/{robot}/`) of the episode's robot.
fn stream<T: WireMessage>(episode: &Episode, topic: &str) -> anyhow::Result<Vec<(u64, T)>> {
    let suffix = format!("/{topic}");
    let key = episode
        .topics()
        .into_iter()
        .find(|k| k.starts_with("falcon/") && k.ends_with(&suffix))
        .with_context(|| format!("{}: no `{topic}` stream", episode.path.display()))?;
    Ok(episode.decode::<T>(&key))
}

/// The recorded streams the running coordinator subscribes to.
struct Streams {
    cameras: Vec<(Camera, Vec<(u64, CameraFrame)>)>,
    arm: Vec<(u64, ArmState)>,
    base: Vec<(u64, BaseState)>,
}

impl Streams {
    fn read(path: &Path) -> anyhow::Result<Self> {
        let episode = EpisodeReader::open(path)?;
        let cameras = [Camera::Wrist, Camera::Body, Camera::Head]
            .into_iter()
            .map(|c| Ok((c, stream(&episode, &format!("cam/{}", c.name()))?)))
            .collect::<anyhow::Result<_>>()?;
        Ok(Self { cameras, arm: stream(&episode, "arm/state")?, base: stream(&episode, "base/state")? })
    }

    /// What the coordinator holds at log time `t`: the newest frame of each camera and both states.
    fn observation_at(&self, t: u64) -> Option<CoordinatorObservation> {
        let frame = |c: Camera| self.cameras.iter().find(|(k, _)| *k == c).and_then(|(_, s)| latest_at(s, t));
        Some(CoordinatorObservation {
            stamp_ns: t,
            wrist: frame(Camera::Wrist)?,
            body: frame(Camera::Body)?,
            head: frame(Camera::Head)?,
            arm: latest_at(&self.arm, t)?,
            base: latest_at(&self.base, t)?,
        })
    }
}

/// Replays the episodes of `paths` (aligned with `arm` / `base` dataset settings, as `falcon train` did)
/// through the coordinator checkpoint in `dir` for `task`, both ways; see the module docs.
pub fn replay_latents(
    dir: &Path,
    task: &Task,
    paths: &[PathBuf],
    arm: &DatasetConfig,
    base: &DatasetConfig,
) -> anyhow::Result<ReplayReport> {
    let device = Device::Cpu;
    let mut deployed = ClipCoordinator::load(dir, task)?;
    let checkpoint = CoordinatorCheckpoint::load(dir, &device)?;
    let meta = &checkpoint.meta;
    let clip = FrozenClip::load(&checkpoint.clip_dir(), &device)?;
    let (head, instruction) = phase_head_and_instruction(&clip, &meta.config.phase, task, &device)?;
    let (data, _) = JointData::load(paths, &[], arm, base, &clip, &head, false)?;
    let fitted = &data.proprio_stats;
    let proprio_stats_max_diff = fitted
        .min
        .iter()
        .zip(&meta.proprio_stats.min)
        .chain(fitted.max.iter().zip(&meta.proprio_stats.max))
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f32::max);

    let p = data.clip_dim;
    let mut episodes = Vec::new();
    for (e, recorded) in data.arm.episodes().iter().enumerate() {
        let streams = Streams::read(&recorded.path)?;
        let mut drift = EpisodeDrift {
            path: recorded.path.clone(),
            ticks: recorded.ticks(),
            h_max: 0.0,
            h_rms: 0.0,
            rho_max: 0.0,
            progress_max: 0.0,
            worst_tick: 0,
        };
        let mut h_sq = 0.0f64;
        for (k, &t) in recorded.tick_ns.iter().enumerate() {
            let tick = data.coordinator_tick(e, k);
            // Training road: the cached inputs, normalised by the checkpoint's bounds, through the adapter.
            let mut proprio = tick.proprio.to_vec();
            meta.proprio_stats.normalize(&mut proprio);
            let views = Tensor::from_slice(tick.views, (1, 3, p), &device)?;
            let proprio = Tensor::from_vec(proprio, (1, PROPRIO_DIM), &device)?;
            let h_train: Vec<f32> =
                checkpoint.adapter.forward(&views, &proprio, &instruction)?.flatten_all()?.to_vec1()?;
            // Deployed road: the recorded messages the coordinator would hold at this tick.
            let obs = streams
                .observation_at(t)
                .with_context(|| format!("{}: tick {k} has no message on some stream", recorded.path.display()))?;
            let live = deployed.encode(&obs)?;
            let h_diff = live.h.iter().zip(&h_train).map(|(a, b)| (a - b).abs()).fold(0.0, f32::max);
            if h_diff > drift.h_max {
                (drift.h_max, drift.worst_tick) = (h_diff, k);
            }
            h_sq += h_train.iter().map(|v| (*v as f64).powi(2)).sum::<f64>() / h_train.len() as f64;
            let (rho, progress) = tick.phase.split_at(tick.phase.len() - 1);
            let rho_diff = live.rho.iter().zip(rho).map(|(a, b)| (a - b).abs()).fold(0.0, f32::max);
            drift.rho_max = drift.rho_max.max(rho_diff);
            drift.progress_max = drift.progress_max.max((live.progress - progress[0]).abs());
        }
        drift.h_rms = (h_sq / recorded.ticks().max(1) as f64).sqrt() as f32;
        episodes.push(drift);
    }
    Ok(ReplayReport { episodes, proprio_stats_max_diff })
}
