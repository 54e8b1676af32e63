//! `falcon-coordinator` command line.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Parser;
use falcon_common::cli::{exit_status, init_logging, CommonArgs, Runtime, Shutdown};
use falcon_common::Role;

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
    /// Task id (overrides coordinator.task).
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
    #[cfg(feature = "test-doubles")]
    if let Some(spec) = &args.encoder_double {
        let encoder = Box::new(crate::doubles::StateEncoder::parse(spec, &config.coordinator.task)?);
        return run(Runtime::start(config, Role::Coordinator, Shutdown::install()?)?, encoder);
    }
    let model = args.model.clone().or_else(|| config.coordinator.model.clone());
    let encoder = load_encoder(model)?;
    run(Runtime::start(config, Role::Coordinator, Shutdown::install()?)?, encoder)
}

/// Loads the coordinator model. There is no built-in fallback: without a checkpoint the coordinator refuses.
pub fn load_encoder(path: Option<PathBuf>) -> anyhow::Result<Box<dyn LatentEncoder>> {
    match path {
        None => anyhow::bail!(
            "no coordinator model: pass --model DIR or set coordinator.model; this build has no coordinator \
             training command and no runtime that loads one yet (only `falcon train-policy`, for the agents)"
        ),
        Some(path) => anyhow::bail!(
            "cannot load coordinator model {}: this build has no CLIP coordinator runtime yet, and no command \
             that trains a coordinator model",
            path.display()
        ),
    }
}
