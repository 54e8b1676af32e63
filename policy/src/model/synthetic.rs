//! Synthetic inputs for benchmarks and profiling: the shipped model's training-time shapes and random
//! observations of the right sizes (images in [0, 1]-ish, proprio and z_t standard normal).

use candle_core::{DType, Device, Result, Tensor};
use candle_nn::VarMap;
use rand::{Rng, RngCore};

use super::{shipped_config, CameraConfig, DiffusionPolicy, PolicyBatch, PolicyConfig, PolicyObs};
use crate::optim::{AdamW, AdamWParams};

/// The shipped policy as it trains: two 64 px cameras randomly cropped to 56.
pub fn training_workload_config() -> PolicyConfig {
    PolicyConfig {
        cameras: vec![CameraConfig::new("wrist", 64, 56), CameraConfig::new("body", 64, 56)],
        ..shipped_config()
    }
}

/// A batch of `b` random observations shaped for `cfg` (a latent only when the config takes one).
pub fn random_obs(cfg: &PolicyConfig, b: usize, rng: &mut impl Rng, dev: &Device) -> Result<PolicyObs> {
    let to = cfg.obs_horizon;
    let images = cfg
        .cameras
        .iter()
        .map(|c| falcon_kernels::randn(rng, (b, to, 3, c.crop_side, c.crop_side), dev)?.affine(0.1, 0.5))
        .collect::<Result<Vec<_>>>()?;
    let proprio = falcon_kernels::randn(rng, (b, to, cfg.proprio_dim), dev)?;
    let latent: Option<Tensor> =
        (cfg.latent_dim > 0).then(|| falcon_kernels::randn(rng, (b, to, cfg.latent_dim), dev)).transpose()?;
    Ok(PolicyObs { images, proprio, latent })
}

/// One training step on a fixed random batch: the loss of `policy`, its backward and an AdamW update of every
/// variable in the policy's `VarMap`.
pub struct TrainingStep {
    pub batch: PolicyBatch,
    opt: AdamW,
}

impl TrainingStep {
    pub fn new(cfg: &PolicyConfig, varmap: &VarMap, b: usize, rng: &mut impl Rng, dev: &Device) -> Result<Self> {
        let obs = random_obs(cfg, b, rng, dev)?;
        let actions = Tensor::zeros((b, cfg.pred_horizon, cfg.action_dim), DType::F32, dev)?;
        let vars = varmap.data().lock().unwrap_or_else(|e| e.into_inner()).clone().into_iter().collect();
        Ok(Self { batch: PolicyBatch { obs, actions }, opt: AdamW::new(vars, AdamWParams::default())? })
    }

    pub fn run(&mut self, policy: &DiffusionPolicy, rng: &mut dyn RngCore, lr: f64) -> Result<()> {
        let loss = policy.compute_loss(&self.batch, rng)?;
        self.opt.step(&loss.backward()?, lr)
    }
}
