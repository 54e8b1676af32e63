//! `falcon store-f16`: re-store trained policy checkpoints' weights as f16 (half the bytes every clone of the
//! repository downloads) and print how far the actions move, so "loses nothing measurable" is a figure.
//!
//! The comparison runs both versions (f32 as trained, f16 as stored; both computed in f32) on the same seeded
//! observations and the same DDIM noise, and reports the action difference in normalised units (actions span
//! [-1, 1]). Shipped checkpoints are then evaluated as stored.

use std::path::PathBuf;

use anyhow::Context;
use candle_core::{Device, Tensor};
use clap::Args;
use falcon_policy::checkpoint::{Checkpoint, WeightDtype};
use falcon_policy::model::{DiffusionPolicy, PolicyConfig, PolicyObs};
use rand::rngs::StdRng;
use rand::SeedableRng;

#[derive(Debug, Args)]
pub struct StoreF16Args {
    /// Policy checkpoint directories (policy.json + model.safetensors), rewritten in place.
    #[arg(required = true)]
    pub checkpoints: Vec<PathBuf>,
    /// Observations (random images, proprioception and z_t) the actions are compared on.
    #[arg(long, default_value_t = 16)]
    pub samples: usize,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

/// How far the f16-stored policy's actions are from the f32 one's, normalised units.
#[derive(Debug, Clone, Copy)]
pub struct ActionDrift {
    pub max_abs: f32,
    pub rms: f32,
}

pub fn run(args: &StoreF16Args) -> anyhow::Result<()> {
    for dir in &args.checkpoints {
        let before = Checkpoint::load(dir, &Device::Cpu)?;
        let obs = random_obs(&before.meta.policy, args.samples, args.seed)?;
        let hash = Checkpoint::restore_weights_as(dir, WeightDtype::F16)?;
        let after = Checkpoint::load(dir, &Device::Cpu)
            .with_context(|| format!("{} does not load after storing as f16", dir.display()))?;
        let drift = action_drift(&before.model, &after.model, &obs, args.seed)?;
        println!(
            "{}: stored as f16 (hash {}), actions over {} observations move by max {:.2e}, rms {:.2e} \
             (normalised units, range [-1, 1])",
            dir.display(),
            &hash[..12],
            args.samples,
            drift.max_abs,
            drift.rms
        );
    }
    Ok(())
}

/// Seeded observations in the policy's input ranges: images in [0, 1], proprioception and z_t standard normal.
pub fn random_obs(cfg: &PolicyConfig, batch: usize, seed: u64) -> anyhow::Result<PolicyObs> {
    let mut rng = StdRng::seed_from_u64(seed);
    let dev = Device::Cpu;
    let h = cfg.obs_horizon;
    let images = cfg
        .cameras
        .iter()
        .map(|c| {
            Ok(falcon_kernels::randn(&mut rng, (batch, h, 3, c.image_side, c.image_side), &dev)?
                .tanh()?
                .affine(0.5, 0.5)?)
        })
        .collect::<anyhow::Result<Vec<Tensor>>>()?;
    let proprio = falcon_kernels::randn(&mut rng, (batch, h, cfg.proprio_dim), &dev)?;
    let latent =
        (cfg.latent_dim > 0).then(|| falcon_kernels::randn(&mut rng, (batch, h, cfg.latent_dim), &dev)).transpose()?;
    Ok(PolicyObs { images, proprio, latent })
}

/// Actions of `a` and `b` on `obs` with the same DDIM noise, compared.
pub fn action_drift(
    a: &DiffusionPolicy,
    b: &DiffusionPolicy,
    obs: &PolicyObs,
    seed: u64,
) -> anyhow::Result<ActionDrift> {
    let diff = (a.sample_seeded(obs, seed)? - b.sample_seeded(obs, seed)?)?.flatten_all()?;
    let max_abs = diff.abs()?.max(0)?.to_scalar::<f32>()?;
    let rms = diff.sqr()?.mean(0)?.sqrt()?.to_scalar::<f32>()?;
    Ok(ActionDrift { max_abs, rms })
}
