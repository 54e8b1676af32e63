//! The centralized program (`falcon agent-centralized`): one checkpoint of a centralized baseline (CDP or ACT)
//! driving both sides. Each side keeps what it has as a decoupled agent — its own Zenoh session as its own role
//! (so the router's access control and the simulator see an arm agent and a base agent), its inputs, runtime,
//! safety monitor and driver — and its policy is its half of the one model ([`crate::centralized`]), shared in
//! this process.

use std::ffi::OsString;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Context;
use clap::{CommandFactory, FromArgMatches, Parser};
use falcon_common::cli::{config_or_print, exit_status, init_logging, CommonArgs, Runtime, Shutdown};

use crate::act::ActPolicy;
use crate::centralized::{split, JointPolicy};
use crate::centralized_diffusion::CentralizedDiffusion;
use crate::run::{run, Driver};
use crate::side::Side;

pub const PROGRAM: &str = "falcon agent-centralized";

#[derive(Debug, Parser)]
pub struct CentralizedArgs {
    #[command(flatten)]
    pub common: CommonArgs,
    /// Checkpoint directory written by `falcon train-cdp` or `falcon train-act`.
    #[arg(long)]
    pub policy: PathBuf,
}

const ACT: &str = falcon_policy::act::ACT_META_FILE;
const CDP: &str = falcon_policy::centralized::CENTRALIZED_META_FILE;

/// Which centralized checkpoint a directory holds, by its metadata file.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum JointKind {
    /// `act.json`, from `falcon train-act`.
    Act,
    /// `centralized.json`, from `falcon train-cdp`.
    Cdp,
}

impl JointKind {
    /// `None` when `dir` holds neither (a side's checkpoint, or nothing).
    pub fn of(dir: &Path) -> Option<JointKind> {
        if dir.join(ACT).is_file() {
            Some(JointKind::Act)
        } else if dir.join(CDP).is_file() {
            Some(JointKind::Cdp)
        } else {
            None
        }
    }

    fn expect(dir: &Path) -> anyhow::Result<JointKind> {
        JointKind::of(dir).with_context(|| {
            format!(
                "{} holds no centralized checkpoint (neither {ACT} from `falcon train-act` nor {CDP} from `falcon \
                 train-cdp`); a side's checkpoint runs in its own agent (`falcon agent-arm`, `falcon agent-base`)",
                dir.display()
            )
        })
    }
}

/// Loads a centralized checkpoint by what its directory holds: ACT's or CDP's metadata file.
pub fn load_joint(dir: &Path) -> anyhow::Result<Box<dyn JointPolicy>> {
    Ok(match JointKind::expect(dir)? {
        JointKind::Act => Box::new(ActPolicy::load(dir)?),
        JointKind::Cdp => Box::new(CentralizedDiffusion::load(dir)?),
    })
}

/// The camera image side a centralized checkpoint was trained at (the simulator renders at it).
pub fn image_side(dir: &Path) -> anyhow::Result<u32> {
    let kind = JointKind::expect(dir)?;
    let file = match kind {
        JointKind::Act => ACT,
        JointKind::Cdp => CDP,
    };
    let bytes = std::fs::read(dir.join(file)).with_context(|| format!("cannot read {}", dir.join(file).display()))?;
    let not_one = || format!("{} is not a valid {file}", dir.display());
    let cameras = match kind {
        JointKind::Act => {
            serde_json::from_slice::<falcon_policy::act::ActMeta>(&bytes).with_context(not_one)?.act.cameras
        }
        JointKind::Cdp => {
            serde_json::from_slice::<falcon_policy::centralized::CentralizedMeta>(&bytes)
                .with_context(not_one)?
                .policy
                .cameras
        }
    };
    let camera = cameras.first().with_context(|| format!("{}: the policy has no camera", dir.display()))?;
    Ok(camera.image_side as u32)
}

/// Parses `argv` (the first item is the program name) and runs both sides until shutdown.
pub fn main_from<Arm: Side, Base: Side, I, T>(argv: I) -> ExitCode
where
    I: IntoIterator<Item = T>,
    T: Into<OsString> + Clone,
{
    let command = CentralizedArgs::command()
        .name(PROGRAM)
        .about("One centralized policy (CDP or ACT) driving the arm and the base, each side as its own agent role");
    let args = match command.try_get_matches_from(argv).and_then(|m| CentralizedArgs::from_arg_matches(&m)) {
        Ok(args) => args,
        Err(e) => e.exit(),
    };
    init_logging(&args.common.log);
    exit_status(PROGRAM, start::<Arm, Base>(&args))
}

fn start<Arm: Side, Base: Side>(args: &CentralizedArgs) -> anyhow::Result<()> {
    let Some(config) = config_or_print(&args.common)? else { return Ok(()) };
    let (arm, base) = split::<Arm, Base>(load_joint(&args.policy)?)?;
    let shutdown = Shutdown::install()?;
    let arm_runtime = Runtime::start(config.clone(), Arm::POLICY_ROLE, shutdown.clone())?;
    let base_runtime = Runtime::start(config, Base::POLICY_ROLE, shutdown.clone())?;
    // A side that fails stops the other: half a centralized policy cannot plan.
    let side = |name: &str, result: anyhow::Result<()>| {
        if result.is_err() {
            shutdown.request();
        }
        result.map_err(|e| e.context(format!("the {name} side")))
    };
    let (arm_result, base_result) = std::thread::scope(|s| {
        let arm = s.spawn(|| side(Arm::NAME, run::<Arm>(arm_runtime, Driver::Policy(Box::new(arm)))));
        let base = side(Base::NAME, run::<Base>(base_runtime, Driver::Policy(Box::new(base))));
        (arm.join().unwrap_or_else(|_| Err(anyhow::anyhow!("the arm side panicked"))), base)
    });
    arm_result.and(base_result)
}
