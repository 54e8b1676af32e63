//! The embedded robot: its URDF, joint and frame names, the whole-body kinematic model (legs, arm, gripper,
//! camera mounts), the arm chain's FK/IK, pose helpers, the standing pose, and the arm's low-level drivers
//! (end-effector interpolation and IK to joint targets).
//!
//! Everything that knows the robot's body lives here, below the programs: the simulator, the arm agent and the
//! locomotion controller all read the same model, so no program depends on another to learn the robot's shape.

pub mod arm_driver;
pub mod joint_driver;
pub mod kinematics;
pub mod model;
pub mod pose;

use falcon_common::msg::{Camera, Pose, ARM_JOINTS, LEG_JOINTS};

pub use arm_driver::ArmDriver;
pub use joint_driver::JointDriver;
pub use kinematics::{ArmKinematics, IkError, KinematicsError};
pub use model::RobotModel;
pub use pose::{iso_to_pose, pose_to_iso};

/// The embedded default robot (the simulator's): a Go2-sized quadruped with a 6-DoF arm and parallel gripper.
pub const EMBEDDED_URDF: &str = include_str!("../urdf/falcon_go2_arm.urdf");

/// Root link of the arm chain; arm poses are expressed in its frame.
pub const ARM_BASE_LINK: &str = "arm_base";
/// Tool-centre-point link, between the fingertips.
pub const EE_LINK: &str = "ee";
/// The arm's actuated joints, base to tool.
pub const ARM_JOINT_NAMES: [&str; ARM_JOINTS] =
    ["arm_joint1", "arm_joint2", "arm_joint3", "arm_joint4", "arm_joint5", "arm_joint6"];
/// Legs in the order of the 12 leg joint values (3 per leg: hip, thigh, calf).
pub const LEGS: [&str; 4] = ["FL", "FR", "RL", "RR"];
/// The 12 leg joints in the order of `BaseState::joint_positions` and `LegJointCommand`.
pub const LEG_JOINT_NAMES: [&str; LEG_JOINTS] = [
    "FL_hip_joint",
    "FL_thigh_joint",
    "FL_calf_joint",
    "FR_hip_joint",
    "FR_thigh_joint",
    "FR_calf_joint",
    "RL_hip_joint",
    "RL_thigh_joint",
    "RL_calf_joint",
    "RR_hip_joint",
    "RR_thigh_joint",
    "RR_calf_joint",
];
/// Prismatic finger joints; each opens by half the gripper opening.
pub const FINGER_JOINTS: [&str; 2] = ["gripper_left_joint", "gripper_right_joint"];
/// Named frames `RobotModel::frame` always knows for the embedded robot.
pub const FRAMES: [&str; 5] = ["arm_base", "ee", "wrist_camera", "head_camera", "body_camera"];
/// Trunk centre height above the floor when standing, metres.
pub const STANDING_HEIGHT: f32 = 0.30;

/// The link each camera is mounted on; the camera looks along the link's +x.
pub fn camera_link(camera: Camera) -> &'static str {
    match camera {
        Camera::Wrist => "wrist_camera",
        Camera::Head => "head_camera",
        Camera::Body => "body_camera",
    }
}

/// End-effector pose target in the arm base frame plus gripper opening: what the arm's policy, teleop and
/// experts ask of the arm driver.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArmAction {
    pub pose: Pose,
    pub gripper: f32,
}
