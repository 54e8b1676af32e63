use serde::{Deserialize, Serialize};

use super::Pose;
use crate::codec::{check_finite, ValidationError};

/// Arm joints driven by IK (6-DoF arm; the gripper is commanded separately).
pub const ARM_JOINTS: usize = 6;
/// Leg joints of the quadruped (3 per leg).
pub const LEG_JOINTS: usize = 12;

/// Who produced a command: drivers arbitrate on it and recordings keep it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum CommandSource {
    Policy,
    Teleop,
    /// The driver itself, while holding in safe-stop.
    SafetyHold,
}

/// `a_quad = [vx, vy, wz, pitch, height]`, the base policy's action and the LLC's command input.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct BaseCommand {
    pub seq: u64,
    pub stamp_ns: u64,
    pub source: CommandSource,
    pub vx: f32,
    pub vy: f32,
    pub wz: f32,
    pub pitch: f32,
    pub height: f32,
}

impl BaseCommand {
    /// The command for `a_quad = [vx, vy, wz, pitch, height]`.
    pub fn from_array(seq: u64, stamp_ns: u64, source: CommandSource, a_quad: [f32; 5]) -> Self {
        let [vx, vy, wz, pitch, height] = a_quad;
        Self { seq, stamp_ns, source, vx, vy, wz, pitch, height }
    }

    pub fn as_array(&self) -> [f32; 5] {
        [self.vx, self.vy, self.wz, self.pitch, self.height]
    }

    pub fn validate(&self) -> Result<(), ValidationError> {
        check_finite("a_quad", &self.as_array())
    }
}

/// End-effector target in the arm base frame plus gripper opening: the arm policy's action.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ArmTarget {
    pub seq: u64,
    pub stamp_ns: u64,
    pub source: CommandSource,
    pub pose: Pose,
    /// Gripper opening in metres between the fingers.
    pub gripper: f32,
}

impl ArmTarget {
    pub fn validate(&self) -> Result<(), ValidationError> {
        self.pose.validate("pose")?;
        check_finite("gripper", &[self.gripper])
    }
}

/// Joint position targets for the arm, output of IK and the 100 Hz interpolator.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ArmJointCommand {
    pub seq: u64,
    pub stamp_ns: u64,
    pub positions: [f32; ARM_JOINTS],
    pub gripper: f32,
}

impl ArmJointCommand {
    pub fn validate(&self) -> Result<(), ValidationError> {
        check_finite("positions", &self.positions)?;
        check_finite("gripper", &[self.gripper])
    }
}

/// Joint position targets and PD gains for the legs, output of the low-level locomotion controller.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LegJointCommand {
    pub seq: u64,
    pub stamp_ns: u64,
    pub positions: [f32; LEG_JOINTS],
    pub kp: f32,
    pub kd: f32,
}

impl LegJointCommand {
    pub fn validate(&self) -> Result<(), ValidationError> {
        check_finite("positions", &self.positions)?;
        check_finite("kp", &[self.kp])?;
        check_finite("kd", &[self.kd])?;
        if self.kp < 0.0 || self.kd < 0.0 {
            return Err(ValidationError::new("kp/kd", "gains must be non-negative"));
        }
        Ok(())
    }
}
