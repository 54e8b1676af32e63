//! The arm side's definition for the agent runtime (paper Sec. IV-B): wrist + body cameras, the arm state,
//! end-effector actions, the IK driver at 100 Hz.

use std::path::PathBuf;

use falcon_agent::Side;
use falcon_common::config::FalconConfig;
use falcon_common::msg::{ArmJointCommand, ArmState, ArmTarget, Camera, CommandSource};
use falcon_common::transport::{Node, Publisher};
use falcon_common::{Keys, Role};
use falcon_policy::dataset::spaces::{arm_proprio, pose_from_vector};
use falcon_robot::{ArmAction, ArmKinematics};

use crate::driver::ArmSideDriver;
use crate::teleop::ArmTeleop;

pub struct ArmSide;

impl Side for ArmSide {
    type State = ArmState;
    type Action = ArmAction;
    /// The interpolated end-effector set-point and the joint targets IK made of it.
    type Command = (ArmTarget, ArmJointCommand);
    type Driver = ArmSideDriver;
    type Teleop = ArmTeleop;
    type Outputs = (Publisher<ArmTarget>, Publisher<ArmJointCommand>);

    const NAME: &'static str = "arm";
    const PROGRAM: &'static str = "falcon-agent-arm";
    const ABOUT: &'static str = "FALCON arm agent: wrist + body cameras and z_t in, end-effector targets out";
    const CAMERAS: [Camera; 2] = [Camera::Wrist, Camera::Body];
    const POLICY_ROLE: Role = Role::AgentArm;
    const TELEOP_ROLE: Role = Role::TeleopArm;
    const POLICY_SIDE: falcon_policy::Side = falcon_policy::Side::Arm;
    const KEY_MAP: &'static [&'static str] =
        &["w/s x +/-, a/d y +/-, r/f z +/- (1 cm per press)", "q/e yaw +/- (0.05 rad), space toggles the gripper"];

    fn state_key(keys: &Keys) -> String {
        keys.arm_state()
    }

    fn driver_hz(config: &FalconConfig) -> f64 {
        config.rates.arm_driver_hz
    }

    fn configured_policy(config: &FalconConfig) -> Option<PathBuf> {
        config.agent_arm.policy.clone()
    }

    fn driver(config: &FalconConfig) -> anyhow::Result<ArmSideDriver> {
        let kinematics = match &config.agent_arm.urdf {
            Some(path) => ArmKinematics::from_urdf_path(path)?,
            None => ArmKinematics::embedded()?,
        };
        Ok(ArmSideDriver::new(config.limits.arm.clone(), kinematics))
    }

    fn teleop(config: &FalconConfig) -> ArmTeleop {
        ArmTeleop::new(config.limits.arm.gripper)
    }

    fn outputs(node: &Node, _config: &FalconConfig) -> anyhow::Result<Self::Outputs> {
        Ok((node.publisher(node.keys().arm_target())?, node.publisher(node.keys().arm_joint_cmd())?))
    }

    fn publish(outputs: &Self::Outputs, (target, joints): &Self::Command) -> anyhow::Result<()> {
        outputs.0.put(target)?;
        outputs.1.put(joints)?;
        Ok(())
    }

    fn operator_key(keys: &Keys) -> String {
        keys.arm_operator()
    }

    fn episode_key(keys: &Keys) -> String {
        keys.arm_episode()
    }

    fn status_key(keys: &Keys) -> String {
        keys.arm_status()
    }

    fn command_values((target, _): &Self::Command) -> (Vec<f32>, CommandSource) {
        let mut values = target.pose.position.to_vec();
        values.extend(target.pose.orientation);
        values.push(target.gripper);
        (values, target.source)
    }

    fn command_limits(config: &FalconConfig) -> Vec<(String, Option<[f32; 2]>)> {
        let arm = &config.limits.arm;
        let axis = |i: usize| Some([arm.workspace_min[i], arm.workspace_max[i]]);
        let mut limits = vec![("x".into(), axis(0)), ("y".into(), axis(1)), ("z".into(), axis(2))];
        limits.extend(["qx", "qy", "qz", "qw"].map(|q| (q.to_string(), None)));
        limits.push(("gripper".into(), Some(arm.gripper)));
        limits
    }

    fn proprio(state: &ArmState) -> Vec<f32> {
        arm_proprio(state).to_vec()
    }

    fn action_from_row(row: &[f32]) -> ArmAction {
        let (pose, gripper) = pose_from_vector(row);
        ArmAction { pose, gripper }
    }
}
