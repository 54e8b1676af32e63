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
    main_with(argv, |args, config, task| {
        load_encoder(args.model.clone().or_else(|| config.coordinator.model.clone()), task)
    })
}

/// [`main_from`] with the encoder made by `make_encoder` (test binaries run the real loop with an encoder
/// double this way; shipped binaries never do).
pub fn main_with<I, T>(
    argv: I,
    make_encoder: impl FnOnce(&Args, &falcon_common::FalconConfig, &Task) -> anyhow::Result<Box<dyn LatentEncoder>>,
) -> ExitCode
where
    I: IntoIterator<Item = T>,
    T: Into<std::ffi::OsString> + Clone,
{
    let args = Args::parse_from(argv);
    init_logging(&args.common.log);
    exit_status("falcon-coordinator", start(args, make_encoder))
}

fn start(
    args: Args,
    make_encoder: impl FnOnce(&Args, &falcon_common::FalconConfig, &Task) -> anyhow::Result<Box<dyn LatentEncoder>>,
) -> anyhow::Result<()> {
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
    let encoder = make_encoder(&args, &config, &task)?;
    run(Runtime::start(config, Role::Coordinator, Shutdown::install()?)?, encoder)
}

/// Loads the coordinator checkpoint for `task` (a `falcon train` output: adapter, the task's prompts, the
/// CLIP it reads). There is no built-in fallback: without a checkpoint the coordinator refuses.
pub fn load_encoder(path: Option<PathBuf>, task: &Task) -> anyhow::Result<Box<dyn LatentEncoder>> {
    let Some(path) = path else {
        anyhow::bail!(
            "no coordinator model: pass --model DIR or set coordinator.model (a checkpoint of `falcon train`, \
             e.g. models/t1/coordinator)"
        )
    };
    Ok(Box::new(crate::clip_encoder::ClipCoordinator::load(&path, task)?))
}
