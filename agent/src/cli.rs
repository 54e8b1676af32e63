//! The command line of an agent program (`falcon-agent-arm`, `falcon-agent-base`): the common flags, who
//! drives the side, and the policy or teleop input. One definition for both sides.

use std::ffi::OsString;
use std::path::PathBuf;
use std::process::ExitCode;

use clap::{CommandFactory, FromArgMatches, Parser};
use falcon_common::cli::{config_or_print, exit_status, init_logging, CommonArgs, Runtime, Shutdown};
use falcon_common::FalconConfig;

use crate::diffusion::DiffusionPolicy;
use crate::observation::Observation;
use crate::policy::Policy;
use crate::run::{run, Driver};
use crate::side::Side;

/// Who drives an agent's side.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum ControlMode {
    /// The side's diffusion policy (needs --policy or the config's policy path).
    Policy,
    /// A human, through the same driver, clamps and estop as the policy (see --input).
    Teleop,
}

#[derive(Debug, Parser)]
pub struct AgentArgs {
    #[command(flatten)]
    pub common: CommonArgs,
    #[arg(long, value_enum, default_value = "policy")]
    pub control: ControlMode,
    /// Policy checkpoint directory (overrides the config's agent_arm/agent_base.policy).
    #[arg(long)]
    pub policy: Option<PathBuf>,
    /// Teleop input: keyboard, gamepad, or script:PATH.
    #[arg(long, default_value = "keyboard")]
    pub input: String,
}

/// A side's policy as the agent runs it.
pub type SidePolicy<S> = Box<dyn Policy<Observation<<S as Side>::State>, <S as Side>::Action>>;

/// Parses `argv` (the first item is the program name) as side `S`'s command line and runs the agent.
pub fn main_from<S: Side, I, T>(argv: I) -> ExitCode
where
    I: IntoIterator<Item = T>,
    T: Into<OsString> + Clone,
{
    main_with::<S, _, _>(argv, load_policy::<S>)
}

/// [`main_from`] with the policy made by `make_policy` instead of loaded from a checkpoint (test binaries
/// drive an agent with a policy double this way; shipped binaries never do).
pub fn main_with<S: Side, I, T>(
    argv: I,
    make_policy: impl FnOnce(&AgentArgs, &FalconConfig) -> anyhow::Result<SidePolicy<S>>,
) -> ExitCode
where
    I: IntoIterator<Item = T>,
    T: Into<OsString> + Clone,
{
    let command = AgentArgs::command().name(S::PROGRAM).about(S::ABOUT);
    let args = match command.try_get_matches_from(argv).and_then(|m| AgentArgs::from_arg_matches(&m)) {
        Ok(args) => args,
        Err(e) => e.exit(),
    };
    // An operator replacing the agent gets the terminal view, which log lines would break: they go to a file.
    if args.control == ControlMode::Teleop && crate::teleop::operator::wants_view() {
        falcon_common::cli::init_logging_to_file(&args.common.log, &crate::teleop::operator::default_log_file(S::NAME));
    } else {
        init_logging(&args.common.log);
    }
    exit_status(S::PROGRAM, start::<S>(args, make_policy))
}

fn start<S: Side>(
    args: AgentArgs,
    make_policy: impl FnOnce(&AgentArgs, &FalconConfig) -> anyhow::Result<SidePolicy<S>>,
) -> anyhow::Result<()> {
    let Some(config) = config_or_print(&args.common)? else { return Ok(()) };
    let (role, driver) = match args.control {
        ControlMode::Teleop => (S::TELEOP_ROLE, Driver::Teleop(crate::teleop::open_input(&args.input)?)),
        ControlMode::Policy => (S::POLICY_ROLE, Driver::Policy(make_policy(&args, &config)?)),
    };
    run::<S>(Runtime::start(config, role, Shutdown::install()?)?, driver)
}

/// Loads the side's diffusion policy from `--policy` or the config. There is no built-in fallback: without a
/// checkpoint the agent refuses to start.
pub fn load_policy<S: Side>(args: &AgentArgs, config: &FalconConfig) -> anyhow::Result<SidePolicy<S>> {
    let Some(path) = args.policy.clone().or_else(|| S::configured_policy(config)) else {
        anyhow::bail!(
            "no {side} policy: pass --policy DIR or set agent_{side}.policy; checkpoints are written by \
             `falcon train-policy --side {side}`",
            side = S::NAME
        )
    };
    Ok(Box::new(DiffusionPolicy::<S>::load(&path)?))
}
