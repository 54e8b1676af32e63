//! `falcon-coordinator` command line.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Parser;
use falcon_common::cli::{exit_status, init_logging, CommonArgs, Runtime, Shutdown};
use falcon_common::Role;
use falcon_tasks::Task;

use crate::coordinator::run;
use crate::encoder::LatentEncoder;

#[derive(Debug, Parser)]
#[command(name = "falcon-coordinator", version, about = "FALCON coordinator: all cameras and states in, z_t out")]
pub struct Args {
    #[command(flatten)]
    pub common: CommonArgs,
    /// Coordinator checkpoint directory (overrides coordinator.model).
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Task: a shipped id (`t1`, `t2`) or a task file path (overrides coordinator.task).
    #[arg(long)]
    pub task: Option<String>,
    /// Test-only encoder double with K phases, e.g. `phases=4`. Present only with the `test-doubles` feature.
    #[cfg(feature = "test-doubles")]
    #[arg(long)]
    pub encoder_double: Option<String>,
}

pub fn main() -> ExitCode {
    main_from(std::env::args_os())
}

/// [`main`] with explicit arguments (the first is the program name), for launchers such as `falcon demo`.
pub fn main_from<I, T>(argv: I) -> ExitCode
where
    I: IntoIterator<Item = T>,
    T: Into<std::ffi::OsString> + Clone,
{
    let args = Args::parse_from(argv);
    init_logging(&args.common.log);
    exit_status("falcon-coordinator", start(args))
}

fn start(args: Args) -> anyhow::Result<()> {
    let mut config = args.common.resolve()?;
    if let Some(task) = &args.task {
        config.coordinator.task = task.clone();
    }
    if args.common.print_config {
        print!("{}", config.to_toml());
        return Ok(());
    }
    // The instruction and the phase prompts are what the encoder conditions on: an unknown or malformed task
    // is refused before anything starts.
    let task = Task::load(&config.coordinator.task)?;
    tracing::info!(task = %task.id, phases = task.phases.len(), instruction = %task.instruction, "task");
    #[cfg(feature = "test-doubles")]
    if let Some(spec) = &args.encoder_double {
        let encoder = Box::new(crate::doubles::StateEncoder::parse(spec, &task.id)?);
        return run(Runtime::start(config, Role::Coordinator, Shutdown::install()?)?, encoder);
    }
    let model = args.model.clone().or_else(|| config.coordinator.model.clone());
    let encoder = load_encoder(model, &task)?;
    run(Runtime::start(config, Role::Coordinator, Shutdown::install()?)?, encoder)
}

/// Loads the coordinator model for `task` (its instruction and K phase prompts). There is no built-in
/// fallback: without a checkpoint the coordinator refuses.
pub fn load_encoder(path: Option<PathBuf>, task: &Task) -> anyhow::Result<Box<dyn LatentEncoder>> {
    match path {
        None => anyhow::bail!(
            "no coordinator model: pass --model DIR or set coordinator.model; checkpoints are written by \
             `falcon train --task {}` (joint training with the CLIP adapter)",
            task.id
        ),
        Some(path) => anyhow::bail!(
            "cannot load coordinator model {}: this build has no CLIP coordinator runtime yet (the coordinator \
             issue provides it, together with `falcon train`)",
            path.display()
        ),
    }
}
