//! The base side's definition for the agent runtime (paper Sec. IV-B): head + body cameras, the base state,
//! `a_quad` actions, commands to the low-level locomotion controller at 50 Hz.

use std::path::PathBuf;

use falcon_agent::Side;
use falcon_common::config::FalconConfig;
use falcon_common::msg::{BaseCommand, BaseState, Camera, CommandSource};
use falcon_common::transport::{Node, Publisher};
use falcon_common::{Keys, Role};
use falcon_policy::dataset::spaces::base_proprio;

use crate::driver::BaseDriver;
use crate::teleop::BaseTeleop;
use crate::BaseAction;

pub struct BaseSide;

impl Side for BaseSide {
    type State = BaseState;
    type Action = BaseAction;
    type Command = BaseCommand;
    type Driver = BaseDriver;
    type Teleop = BaseTeleop;
    type Outputs = Publisher<BaseCommand>;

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

    fn outputs(node: &Node) -> anyhow::Result<Publisher<BaseCommand>> {
        node.publisher(node.keys().base_cmd())
    }

    fn publish(outputs: &Publisher<BaseCommand>, command: &BaseCommand) -> anyhow::Result<()> {
        outputs.put(command)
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
