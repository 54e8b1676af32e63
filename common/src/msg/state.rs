use serde::{Deserialize, Serialize};

use super::{Pose, ARM_JOINTS, LEG_JOINTS};
use crate::codec::{check_finite, ValidationError};

/// Proprioception of the arm, published by its driver (or the simulator).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ArmState {
    pub seq: u64,
    pub stamp_ns: u64,
    /// End-effector pose in the arm base frame.
    pub ee_pose: Pose,
    pub joint_positions: [f32; ARM_JOINTS],
    /// Gripper opening in metres between the fingers.
    pub gripper: f32,
}

impl ArmState {
    pub fn validate(&self) -> Result<(), ValidationError> {
        self.ee_pose.validate("ee_pose")?;
        check_finite("joint_positions", &self.joint_positions)?;
        check_finite("gripper", &[self.gripper])
    }
}

/// Proprioception of the legged base: what the LLC observes (paper Eq. s_LLC) plus the tracked pose.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BaseState {
    pub seq: u64,
    pub stamp_ns: u64,
    /// Measured body-frame velocity `[vx, vy, wz]`.
    pub velocity: [f32; 3],
    /// Body pitch in radians (positive nose down).
    pub pitch: f32,
    /// Body height above the floor in metres.
    pub height: f32,
    /// Gravity direction expressed in the body frame (unit vector).
    pub projected_gravity: [f32; 3],
    pub angular_velocity: [f32; 3],
    pub joint_positions: [f32; LEG_JOINTS],
    pub joint_velocities: [f32; LEG_JOINTS],
}

impl BaseState {
    pub fn validate(&self) -> Result<(), ValidationError> {
        check_finite("velocity", &self.velocity)?;
        check_finite("pitch", &[self.pitch])?;
        check_finite("height", &[self.height])?;
        check_finite("projected_gravity", &self.projected_gravity)?;
        check_finite("angular_velocity", &self.angular_velocity)?;
        check_finite("joint_positions", &self.joint_positions)?;
        check_finite("joint_velocities", &self.joint_velocities)
    }
}
