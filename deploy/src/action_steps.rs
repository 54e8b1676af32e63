//! `falcon set-action-steps`: the execution horizon a policy checkpoint runs with (`n_action_steps`: how many
//! actions of each sampled chunk are executed before the policy samples again). Training never reads it, so it
//! is tuned by evaluation after training; fewer steps re-plan more often from fresher observations.

use std::path::PathBuf;

use clap::Args;
use falcon_policy::checkpoint::Checkpoint;

#[derive(Debug, Args)]
pub struct SetActionStepsArgs {
    /// Policy checkpoint directories, rewritten in place (their hash changes).
    #[arg(required = true)]
    pub checkpoints: Vec<PathBuf>,
    /// Actions executed from each sampled chunk before the policy samples again.
    #[arg(long)]
    pub n: usize,
}

/// Rewrites each checkpoint's `n_action_steps` (refused outside what its horizons allow) and prints the new hash.
pub fn set_action_steps(args: &SetActionStepsArgs) -> anyhow::Result<()> {
    for dir in &args.checkpoints {
        let hash = Checkpoint::set_action_steps(dir, args.n)?;
        println!("{}: n_action_steps = {} (hash {})", dir.display(), args.n, &hash[..12]);
    }
    Ok(())
}
