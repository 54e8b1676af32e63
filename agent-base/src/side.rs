//! The base side's definition for the agent runtime (paper Sec. IV-B): head + body cameras, the base state,
//! `a_quad` actions, commands to the low-level locomotion controller at 50 Hz (the robot's, or the learned one
//! on the agent's own thread when `llc.policy` is configured).

use std::path::PathBuf;

use falcon_agent::Side;
use falcon_common::config::FalconConfig;
use falcon_common::msg::{BaseCommand, BaseState, Camera, CommandSource};
use falcon_common::transport::{Node, Publisher};
use falcon_common::{Keys, Role};
use falcon_llc::legs::LegThread;
use falcon_policy::dataset::spaces::base_proprio;

use crate::driver::BaseDriver;
use crate::teleop::BaseTeleop;
use crate::BaseAction;

pub struct BaseSide;

/// Where the base side's commands go: `a_quad` on the wire (the robot's own locomotion controller, the
/// simulator, recorders) and, with `llc.policy` configured, the learned leg controller running as the agent's
/// low-level driver on its own thread, which publishes the leg joint commands.
pub struct BaseOutputs {
    pub a_quad: Publisher<BaseCommand>,
    pub legs: Option<LegThread>,
}

impl Side for BaseSide {
    type State = BaseState;
    type Action = BaseAction;
    type Command = BaseCommand;
    type Driver = BaseDriver;
    type Teleop = BaseTeleop;
    type Outputs = BaseOutputs;

    const NAME: &'static str = "base";
    const PROGRAM: &'static str = "falcon-agent-base";
    const ABOUT: &'static str = "FALCON base agent: head + body cameras and z_t in, a_quad out";
    const CAMERAS: [Camera; 2] = [Camera::Head, Camera::Body];
    const POLICY_ROLE: Role = Role::AgentBase;
    const TELEOP_ROLE: Role = Role::TeleopBase;
    const POLICY_SIDE: falcon_policy::Side = falcon_policy::Side::Base;
    const KEY_MAP: &'static [&'static str] = &[
        "w/s vx +/-, a/d vy +/-, q/e wz +/- (0.1 m/s, 0.2 rad/s per press)",
        "r/f pitch +/-, t/g height +/-, space zeroes the velocities",
    ];

    fn state_key(keys: &Keys) -> String {
        keys.base_state()
    }

    fn driver_hz(config: &FalconConfig) -> f64 {
        config.rates.base_cmd_hz
    }

    fn configured_policy(config: &FalconConfig) -> Option<PathBuf> {
        config.agent_base.policy.clone()
    }

    fn driver(config: &FalconConfig) -> anyhow::Result<BaseDriver> {
        Ok(BaseDriver::new(config.limits.base.clone()))
    }

    fn teleop(config: &FalconConfig) -> BaseTeleop {
        BaseTeleop::new(config.limits.base.clone())
    }

    fn outputs(node: &Node, config: &FalconConfig) -> anyhow::Result<BaseOutputs> {
        let legs = match &config.llc.policy {
            Some(dir) => Some(LegThread::spawn(node, config, dir)?),
            None => None,
        };
        Ok(BaseOutputs { a_quad: node.publisher(node.keys().base_cmd())?, legs })
    }

    fn publish(outputs: &BaseOutputs, command: &BaseCommand) -> anyhow::Result<()> {
        if let Some(legs) = &outputs.legs {
            legs.send(command);
        }
        outputs.a_quad.put(command)
    }

    fn operator_key(keys: &Keys) -> String {
        keys.base_operator()
    }

    fn episode_key(keys: &Keys) -> String {
        keys.base_episode()
    }

    fn status_key(keys: &Keys) -> String {
        keys.base_status()
    }

    fn command_values(command: &BaseCommand) -> (Vec<f32>, CommandSource) {
        (command.as_array().to_vec(), command.source)
    }

    fn command_limits(config: &FalconConfig) -> Vec<(String, Option<[f32; 2]>)> {
        let b = &config.limits.base;
        [("vx", b.vx), ("vy", b.vy), ("wz", b.wz), ("pitch", b.pitch), ("height", b.height)]
            .map(|(name, range)| (name.to_string(), Some(range)))
            .to_vec()
    }

    fn proprio(state: &BaseState) -> Vec<f32> {
        base_proprio(state).to_vec()
    }

    fn action_from_row(row: &[f32]) -> BaseAction {
        [row[0], row[1], row[2], row[3], row[4]]
    }
}
