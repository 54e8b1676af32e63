//! The arm side's driver: every end-effector goal (policy or teleop) goes through the robot's arm driver
//! (workspace clamp, bounded-speed interpolation, hold) and then IK to joint targets.

use falcon_agent::SideDriver;
use falcon_common::config::ArmLimits;
use falcon_common::msg::{ArmJointCommand, ArmState, ArmTarget, CommandSource, ARM_JOINTS};
use falcon_common::safety::SafetyState;
use falcon_robot::{ArmAction, ArmDriver, ArmKinematics, JointDriver};

use crate::side::ArmSide;

pub struct ArmSideDriver {
    setpoints: ArmDriver,
    joints: JointDriver,
}

impl ArmSideDriver {
    pub fn new(limits: ArmLimits, kinematics: ArmKinematics) -> Self {
        Self { setpoints: ArmDriver::new(limits), joints: JointDriver::new(kinematics, [0.0; ARM_JOINTS]) }
    }

    pub fn ik_failures(&self) -> u64 {
        self.joints.ik_failures
    }
}

impl SideDriver<ArmSide> for ArmSideDriver {
    fn observe(&mut self, state: &ArmState) {
        self.setpoints.observe(state);
        self.joints.observe(state);
    }

    fn current(&self) -> Option<ArmAction> {
        self.setpoints.setpoint()
    }

    fn set_goal(&mut self, action: ArmAction, source: CommandSource) {
        self.setpoints.set_goal(action, source);
    }

    fn clear_goal(&mut self) {
        self.setpoints.clear_goal();
    }

    fn has_goal(&self) -> bool {
        self.setpoints.has_goal()
    }

    fn reset(&mut self) {
        self.setpoints.reset();
        self.joints.reset();
    }

    fn step(&mut self, safety: SafetyState, dt: f32, now_ns: u64) -> Option<(ArmTarget, ArmJointCommand)> {
        let target = self.setpoints.step(safety, dt, now_ns)?;
        let joints = self.joints.step(&target);
        Some((target, joints))
    }

    fn status(&self) -> serde_json::Value {
        serde_json::json!({
            "setpoint": self.setpoints.setpoint().map(|a| a.pose.position),
            "clamped": self.setpoints.clamped,
            "rejected": self.setpoints.rejected,
            "ik_failures": self.joints.ik_failures,
        })
    }
}
