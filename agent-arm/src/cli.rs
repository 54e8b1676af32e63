//! `falcon-agent-arm` command line.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Parser;
use falcon_common::agent::Policy;
use falcon_common::cli::{
    config_or_print, exit_status, init_logging, CommonArgs, ControlArgs, ControlMode, Runtime, Shutdown,
};
use falcon_common::Role;

use crate::agent::{run, Control};
use crate::{ArmAction, ArmObservation};

#[derive(Debug, Parser)]
#[command(
    name = "falcon-agent-arm",
    version,
    about = "FALCON arm agent: wrist + body cameras and z_t in, end-effector targets out"
)]
pub struct Args {
    #[command(flatten)]
    pub common: CommonArgs,
    #[command(flatten)]
    pub control: ControlArgs,
    /// Test-only constant policy, e.g. `x=0.35,z=0.28,gripper=0.04`. Present only in builds with the `test-doubles` feature.
    #[cfg(feature = "test-doubles")]
    #[arg(long)]
    pub policy_double: Option<String>,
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
    exit_status("falcon-agent-arm", start(args))
}

fn start(args: Args) -> anyhow::Result<()> {
    let Some(config) = config_or_print(&args.common)? else { return Ok(()) };
    let (role, control) = match args.control.control {
        ControlMode::Teleop => {
            (Role::TeleopArm, Control::Teleop(falcon_common::teleop::open_input(&args.control.input)?))
        }
        ControlMode::Policy => (Role::AgentArm, Control::Policy(policy(&args, &config)?)),
    };
    run(Runtime::start(config, role, Shutdown::install()?)?, control)
}

fn policy(
    args: &Args,
    config: &falcon_common::FalconConfig,
) -> anyhow::Result<Box<dyn Policy<ArmObservation, ArmAction>>> {
    #[cfg(feature = "test-doubles")]
    if let Some(spec) = &args.policy_double {
        return Ok(Box::new(crate::doubles::ConstantPolicy::parse(spec)?));
    }
    load_policy(args.control.policy.clone().or_else(|| config.agent_arm.policy.clone()))
}

/// Loads the arm diffusion policy. There is no built-in fallback: without a checkpoint the agent refuses.
pub fn load_policy(path: Option<PathBuf>) -> anyhow::Result<Box<dyn Policy<ArmObservation, ArmAction>>> {
    match path {
        None => anyhow::bail!(
            "no arm policy: pass --policy DIR or set agent_arm.policy; checkpoints are written by \
             `falcon train-policy --side arm`"
        ),
        Some(path) => Ok(Box::new(crate::diffusion::ArmDiffusionPolicy::load(&path)?)),
    }
}
