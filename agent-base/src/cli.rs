//! `falcon-agent-base` command line.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, ValueEnum};
use falcon_common::agent::Policy;
use falcon_common::cli::{init_logging, CommonArgs, Runtime, Shutdown};
use falcon_common::Role;

use crate::agent::{run, Control};
use crate::{BaseAction, BaseObservation};

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum ControlMode {
    /// The base diffusion policy drives (needs --policy or agent_base.policy).
    Policy,
    /// A human drives the base side through the same driver, clamps and estop (see --input).
    Teleop,
}

#[derive(Debug, Parser)]
#[command(name = "falcon-agent-base", version, about = "FALCON base agent: head + body cameras and z_t in, a_quad out")]
pub struct Args {
    #[command(flatten)]
    pub common: CommonArgs,
    #[arg(long, value_enum, default_value = "policy")]
    pub control: ControlMode,
    /// Base policy checkpoint directory (overrides agent_base.policy).
    #[arg(long)]
    pub policy: Option<PathBuf>,
    /// Teleop input: keyboard, gamepad, or script:PATH.
    #[arg(long, default_value = "keyboard")]
    pub input: String,
    /// Test-only constant policy, e.g. `vx=0.2,wz=0.1`. Present only in builds with the `test-doubles` feature.
    #[cfg(feature = "test-doubles")]
    #[arg(long)]
    pub policy_double: Option<String>,
}

pub fn main() -> ExitCode {
    let args = Args::parse();
    init_logging(&args.common.log);
    match start(args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("falcon-agent-base: {e:#}");
            ExitCode::from(2)
        }
    }
}

fn start(args: Args) -> anyhow::Result<()> {
    let config = args.common.resolve()?;
    if args.common.print_config {
        print!("{}", config.to_toml());
        return Ok(());
    }
    let control = match args.control {
        ControlMode::Teleop => Control::Teleop(falcon_common::teleop::open_input(&args.input)?),
        ControlMode::Policy => {
            #[cfg(feature = "test-doubles")]
            if let Some(spec) = &args.policy_double {
                let policy: Box<dyn Policy<BaseObservation, BaseAction>> =
                    Box::new(crate::doubles::ConstantPolicy::parse(spec)?);
                return run(Runtime::start(config, Role::AgentBase, Shutdown::install()?)?, Control::Policy(policy));
            }
            let path = args.policy.clone().or_else(|| config.agent_base.policy.clone());
            Control::Policy(load_policy(path)?)
        }
    };
    let role = if args.control == ControlMode::Teleop { Role::TeleopBase } else { Role::AgentBase };
    run(Runtime::start(config, role, Shutdown::install()?)?, control)
}

/// Loads the base diffusion policy. There is no built-in fallback: without a checkpoint the agent refuses.
pub fn load_policy(path: Option<PathBuf>) -> anyhow::Result<Box<dyn Policy<BaseObservation, BaseAction>>> {
    match path {
        None => anyhow::bail!(
            "no base policy: pass --policy DIR or set agent_base.policy; checkpoints are written by \
             `falcon train-policy --side base`"
        ),
        Some(path) => anyhow::bail!(
            "cannot load base policy {}: this build has no diffusion-policy runtime yet (the policy crate of \
             issue #4 provides it, together with `falcon train-policy --side base`)",
            path.display()
        ),
    }
}
