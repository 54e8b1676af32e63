//! `falcon check-latents`: replays recorded episodes through a trained run's coordinator both ways (the
//! training data path and the running coordinator) and prints how far its `z_t` lands from what the policies
//! were trained on (`falcon_train::replay`).

use std::path::PathBuf;

use anyhow::Context;
use candle_core::Device;
use clap::Args;
use falcon_policy::checkpoint::Checkpoint;

#[derive(Debug, Args)]
pub struct CheckLatentsArgs {
    /// The output directory of `falcon train` (coordinator/, arm/, base/).
    #[arg(long)]
    pub run: PathBuf,
    /// Episode files or directories of them, as given to `falcon train --data`.
    #[arg(long, required = true, num_args = 1..)]
    pub data: Vec<PathBuf>,
}

pub fn run(args: &CheckLatentsArgs) -> anyhow::Result<()> {
    let coordinator = args.run.join("coordinator");
    let meta = falcon_coordinator::model::CoordinatorCheckpoint::load(&coordinator, &Device::Cpu)?.meta;
    let task = falcon_tasks::Task::load(&meta.task.id)?;
    // The alignment each side was trained with, as its checkpoint records it.
    let dataset = |side: &str| {
        Checkpoint::load(&args.run.join(side), &Device::Cpu)
            .map(|c| c.meta.dataset)
            .with_context(|| format!("reading the {side} checkpoint of {}", args.run.display()))
    };
    let report =
        falcon_train::replay::replay_latents(&coordinator, &task, &args.data, &dataset("arm")?, &dataset("base")?)?;
    print!("{report}");
    Ok(())
}
