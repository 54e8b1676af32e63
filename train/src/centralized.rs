//! `falcon train-cdp`: the paper's centralized diffusion policy baseline (CDP) — one diffusion policy over all
//! three cameras and both sides' proprioception that predicts the joint arm + base action — on the same recorded
//! episodes as `falcon train`, both sides paired tick by tick as there ([`Paired`]). The run is the one-policy
//! trainer's ([`falcon_policy::train::train_source`]: seeded, resumable, progress bar, `loss.csv`, `loss.png`);
//! the checkpoint is a [`falcon_policy::centralized`] one, which only a centralized program loads.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use anyhow::ensure;
use candle_core::{Device, Tensor};
use falcon_policy::centralized::{self, CentralizedCheckpoint, CentralizedMeta, CAMERAS};
use falcon_policy::checkpoint::TrainingRecord;
use falcon_policy::dataset::{DatasetConfig, LoadReport};
use falcon_policy::model::{CameraConfig, PolicyBatch, PolicyConfig, PolicyObs};
use falcon_policy::train::{to_policy_batch, train_source, RunSettings, RunSummary, TrainSource};
use rand::rngs::StdRng;

use crate::joint_data::Paired;

/// What to train and where.
#[derive(Debug, Clone)]
pub struct CentralizedJob {
    pub data: Vec<PathBuf>,
    pub run: RunSettings,
    /// The arm's cameras (wrist, body) are cut as the arm's dataset says, the head camera as the base's.
    pub arm_dataset: DatasetConfig,
    pub base_dataset: DatasetConfig,
    /// Model sizes; dims, cameras and horizons are filled in from the data.
    pub policy: PolicyConfig,
}

/// Both sides' paired samples as one joint policy's batches.
struct CentralizedSource {
    paired: Paired,
    config: PolicyConfig,
}

impl CentralizedSource {
    fn new(paired: Paired, model: &PolicyConfig) -> Self {
        let (arm, base) = (&paired.arm, &paired.base);
        let camera =
            |c: falcon_common::msg::Camera, image: usize, crop: usize| CameraConfig::new(c.name(), image, crop);
        let cameras = vec![
            camera(CAMERAS[0], arm.image_side(), arm.crop_side()),
            camera(CAMERAS[1], arm.image_side(), arm.crop_side()),
            camera(CAMERAS[2], base.image_side(), base.crop_side()),
        ];
        let config = PolicyConfig {
            action_dim: centralized::action_dim(),
            proprio_dim: centralized::proprio_dim(),
            cameras,
            obs_horizon: arm.config.obs_horizon,
            pred_horizon: arm.config.pred_horizon,
            latent_dim: 0,
            ..model.clone()
        };
        Self { paired, config }
    }
}

impl TrainSource for CentralizedSource {
    fn label(&self) -> String {
        "centralized".into()
    }

    fn policy_config(&self) -> &PolicyConfig {
        &self.config
    }

    fn train_indices(&self) -> Vec<usize> {
        self.paired.indices_in(&self.paired.arm.split().train)
    }

    fn val_indices(&self) -> Vec<usize> {
        self.paired.indices_in(&self.paired.arm.split().val)
    }

    fn batch(&self, picks: &[usize], rng: &mut StdRng, train: bool, device: &Device) -> anyhow::Result<PolicyBatch> {
        let p = &self.paired;
        let arm_picks: Vec<usize> = picks.iter().map(|&i| p.samples[i].arm).collect();
        let base_picks: Vec<usize> = picks.iter().map(|&i| p.samples[i].base).collect();
        let arm = to_policy_batch(&p.arm.batch(&arm_picks, rng, train), device)?;
        let base = to_policy_batch(&p.base.batch(&base_picks, rng, train), device)?;
        // The arm's cameras are [wrist, body], the base's [head, body]: the joint policy takes wrist, body, head.
        let images = vec![arm.obs.images[0].clone(), arm.obs.images[1].clone(), base.obs.images[0].clone()];
        let proprio = Tensor::cat(&[&arm.obs.proprio, &base.obs.proprio], 2)?;
        let actions = Tensor::cat(&[&arm.actions, &base.actions], 2)?;
        Ok(PolicyBatch { obs: PolicyObs { images, proprio, latent: None }, actions })
    }

    fn episodes(&self) -> usize {
        self.paired.arm.episodes().len()
    }

    fn save(&self, out: &Path, weights: &HashMap<String, Tensor>, training: TrainingRecord) -> anyhow::Result<String> {
        let meta = CentralizedMeta {
            format: centralized::CENTRALIZED_FORMAT,
            policy: self.config.clone(),
            dataset: self.paired.arm.config.clone(),
            arm_stats: self.paired.arm.stats().clone(),
            base_stats: self.paired.base.stats().clone(),
            training,
            weights_sha256: String::new(),
        };
        CentralizedCheckpoint::save(out, meta, weights)
    }
}

/// Trains the centralized policy; see the module docs.
pub fn train_centralized(job: &CentralizedJob) -> anyhow::Result<(RunSummary, LoadReport)> {
    let paired = Paired::load(&job.data, &job.arm_dataset, &job.base_dataset)?;
    let report = paired.report.clone();
    let source = CentralizedSource::new(paired, &job.policy);
    ensure!(!source.train_indices().is_empty(), "no joint training samples in {:?}", job.data);
    Ok((train_source(&job.run, &source)?, report))
}
