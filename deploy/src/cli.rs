//! `falcon` command line.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use clap::{Parser, Subcommand};
use falcon_common::cli::{config_or_print, exit_status, init_logging, CommonArgs, Runtime, Shutdown};
use falcon_common::config::FalconConfig;
use falcon_common::Role;

#[derive(Debug, Parser)]
#[command(name = "falcon", version, about = "FALCON operator and deployment tools")]
pub struct Args {
    #[command(flatten)]
    pub common: CommonArgs,
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Run a Zenoh router (default listen tcp/0.0.0.0:7447) for multi-host deployments.
    Router,
    /// Show every running program: what it reads and writes, drops, safety state.
    Status,
    /// Engage the emergency stop on every driver (or --release it).
    Estop {
        #[arg(long)]
        release: bool,
        #[arg(long, default_value = "operator")]
        reason: String,
    },
    /// Record every stream of the robot, one MCAP file per episode (Reset .. Result), until SIGINT/SIGTERM.
    Record {
        /// Directory for the episode files (created if missing).
        #[arg(long)]
        out: PathBuf,
    },
    /// Benchmarks.
    #[command(subcommand)]
    Bench(Bench),
}

#[derive(Debug, Subcommand)]
pub enum Bench {
    /// z_t latency through the FALCON path against raw Zenoh pub/sub of the same bytes.
    Latency(crate::bench_latency::LatencyArgs),
}

pub fn main() -> ExitCode {
    let args = Args::parse();
    init_logging(&args.common.log);
    exit_status("falcon", dispatch(args))
}

fn dispatch(args: Args) -> anyhow::Result<()> {
    let Some(config) = config_or_print(&args.common)? else { return Ok(()) };
    match args.command {
        Command::Router => crate::tools::router(config),
        Command::Status => crate::tools::status(config),
        Command::Estop { release, reason } => crate::tools::estop(config, release, &reason),
        Command::Record { out } => record(config, &out),
        Command::Bench(Bench::Latency(a)) => crate::bench_latency::run(&a),
    }
}

/// Runs the episode recorder until SIGINT/SIGTERM, then prints what it recorded.
fn record(config: FalconConfig, out: &Path) -> anyhow::Result<()> {
    let rt = Runtime::start(config, Role::Recorder, Shutdown::install()?)?;
    tracing::info!(robot = %rt.config.robot, out = %out.display(), "recording episodes");
    let stats = falcon_record::run_recorder(&rt.node, out, || rt.shutdown.requested())?;
    print!("{stats}");
    Ok(())
}
