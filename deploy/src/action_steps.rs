//! `falcon set-action-steps`: the execution horizon a policy checkpoint runs with (`n_action_steps`: how many
//! actions of each sampled chunk are executed before the policy samples again). Training never reads it, so it
//! is tuned by evaluation after training; fewer steps re-plan more often from fresher observations. The same
//! for the DDIM steps each chunk is denoised with (`--inference-steps`).

use std::path::PathBuf;

use clap::Args;
use falcon_policy::checkpoint::Checkpoint;

#[derive(Debug, Args)]
#[command(group(clap::ArgGroup::new("setting").required(true).multiple(true).args(["n", "inference_steps"])))]
pub struct SetActionStepsArgs {
    /// Policy checkpoint directories, rewritten in place (their hash changes).
    #[arg(required = true)]
    pub checkpoints: Vec<PathBuf>,
    /// Actions executed from each sampled chunk before the policy samples again.
    #[arg(long)]
    pub n: Option<usize>,
    /// DDIM denoising steps per sampled chunk (`num_inference_steps`; at most the training timesteps): more
    /// steps, finer actions, longer inference.
    #[arg(long)]
    pub inference_steps: Option<usize>,
}

/// Rewrites each checkpoint's `n_action_steps` and/or `num_inference_steps` (refused outside what its
/// configuration allows) and prints the new hash.
pub fn set_action_steps(args: &SetActionStepsArgs) -> anyhow::Result<()> {
    for dir in &args.checkpoints {
        let hash = Checkpoint::set_sampling(dir, args.n, args.inference_steps)?;
        let meta = Checkpoint::load(dir, &candle_core::Device::Cpu)?.meta;
        let (n, steps) = (meta.policy.n_action_steps, meta.policy.num_inference_steps);
        println!("{}: n_action_steps = {n}, num_inference_steps = {steps} (hash {})", dir.display(), &hash[..12]);
    }
    Ok(())
}
