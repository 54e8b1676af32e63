//! Joint targets from the end-effector set-points: IK of each `ArmTarget`, seeded from the last feasible
//! solution, holding that solution when IK fails.

use falcon_common::msg::{ArmJointCommand, ArmState, ArmTarget, ARM_JOINTS};

use crate::kinematics::{ArmKinematics, IkError};

/// Gripper opening range between the fingers, metres (two fingers, 0..0.04 m each).
pub const GRIPPER_RANGE: [f32; 2] = [0.0, 0.08];

/// IK attempts per set-point in the 100 Hz loop: the seed (the last solution, a small step away) nearly always
/// converges; a full search (`ArmKinematics::attempts`, ~12 ms when nothing is found) would overrun the period.
pub const DRIVER_IK_ATTEMPTS: usize = 6;

/// Turns end-effector set-points into joint position targets.
pub struct JointDriver {
    kinematics: ArmKinematics,
    /// Last feasible joint target (the IK seed and what is held on failure).
    last: [f32; ARM_JOINTS],
    /// Whether `last` came from IK or a measured state (false: still the initial guess).
    seeded: bool,
    failing: bool,
    last_error: Option<IkError>,
    seq: u64,
    /// Set-points for which IK found no solution (the last feasible target was held instead).
    pub ik_failures: u64,
}

impl JointDriver {
    /// Starts from `initial` joint positions (clamped to the limits) until a state or a solution replaces them.
    pub fn new(mut kinematics: ArmKinematics, initial: [f32; ARM_JOINTS]) -> Self {
        kinematics.attempts = kinematics.attempts.min(DRIVER_IK_ATTEMPTS);
        let last = kinematics.clamp(&initial);
        Self { kinematics, last, seeded: false, failing: false, last_error: None, seq: 0, ik_failures: 0 }
    }

    pub fn kinematics(&self) -> &ArmKinematics {
        &self.kinematics
    }

    /// Seeds IK from the measured joints until the first feasible solution exists.
    pub fn observe(&mut self, state: &ArmState) {
        if !self.seeded && state.joint_positions.iter().all(|v| v.is_finite()) {
            self.last = self.kinematics.clamp(&state.joint_positions);
            self.seeded = true;
        }
    }

    /// Forgets the last solution as a seed: the next measured state seeds IK again.
    pub fn reset(&mut self) {
        self.seeded = false;
        self.failing = false;
        self.last_error = None;
    }

    /// The joint target held now.
    pub fn last_solution(&self) -> [f32; ARM_JOINTS] {
        self.last
    }

    /// Why the latest set-point failed, while a failure streak lasts.
    pub fn last_error(&self) -> Option<&IkError> {
        self.last_error.as_ref()
    }

    /// Joint command for `target`: its IK solution, or the last feasible one held when IK fails.
    pub fn step(&mut self, target: &ArmTarget) -> ArmJointCommand {
        match self.kinematics.ik(&target.pose, &self.last) {
            Ok(q) => {
                if self.failing {
                    tracing::info!(failures = self.ik_failures, "arm IK recovered");
                }
                self.last = self.kinematics.clamp(&q);
                self.seeded = true;
                self.failing = false;
                self.last_error = None;
            }
            Err(e) => {
                self.ik_failures += 1;
                if !self.failing {
                    tracing::warn!(error = %e, position = ?target.pose.position, "arm IK failed; holding the last feasible joint target");
                }
                self.failing = true;
                self.last_error = Some(e);
            }
        }
        self.seq += 1;
        let gripper = if target.gripper.is_finite() { target.gripper } else { GRIPPER_RANGE[0] };
        ArmJointCommand {
            seq: self.seq,
            stamp_ns: target.stamp_ns,
            positions: self.last,
            gripper: gripper.clamp(GRIPPER_RANGE[0], GRIPPER_RANGE[1]),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use falcon_common::msg::{CommandSource, Pose};

    fn target(pose: Pose, gripper: f32) -> ArmTarget {
        ArmTarget { seq: 1, stamp_ns: 5, source: CommandSource::Policy, pose, gripper }
    }

    #[test]
    fn feasible_targets_are_tracked_and_gripper_clamped() {
        let kin = ArmKinematics::embedded().unwrap();
        let q = [0.3, 0.5, 0.2, -0.2, 0.4, 0.1];
        let pose = kin.fk(&q);
        let mut driver = JointDriver::new(kin, [0.0; 6]);
        let cmd = driver.step(&target(pose, 0.2));
        assert_eq!(cmd.gripper, 0.08);
        assert_eq!(cmd.stamp_ns, 5);
        assert!(driver.kinematics().fk(&cmd.positions).distance(&pose) < 0.002);
        assert_eq!(driver.step(&target(pose, -1.0)).gripper, 0.0);
        assert_eq!(driver.ik_failures, 0);
    }

    #[test]
    fn infeasible_targets_hold_the_last_solution_and_are_counted() {
        let kin = ArmKinematics::embedded().unwrap();
        let q = [-0.4, 0.6, 0.1, 0.3, -0.3, 0.0];
        let pose = kin.fk(&q);
        let mut driver = JointDriver::new(kin, [0.0; 6]);
        let good = driver.step(&target(pose, 0.04)).positions;
        let far = Pose { position: [1.5, 0.0, 0.3], orientation: [0.0, 0.0, 0.0, 1.0] };
        let inside = Pose { position: [0.0, 0.0, -0.05], orientation: [0.0, 0.0, 0.0, 1.0] };
        for bad in [far, inside, far] {
            let cmd = driver.step(&target(bad, 0.04));
            assert_eq!(cmd.positions, good);
        }
        assert_eq!(driver.ik_failures, 3);
        assert!(driver.last_error().is_some());
        // Recovery clears the streak but keeps the count.
        let cmd = driver.step(&target(pose, 0.04));
        assert!(driver.kinematics().fk(&cmd.positions).distance(&pose) < 0.002);
        assert!(driver.last_error().is_none());
        assert_eq!(driver.ik_failures, 3);
    }

    #[test]
    fn output_stays_within_joint_limits() {
        let kin = ArmKinematics::embedded().unwrap();
        let limits = kin.joint_limits();
        let driver = JointDriver::new(kin, [10.0, -10.0, f32::NAN, 0.0, 5.0, -5.0]);
        for (v, [lo, hi]) in driver.last_solution().iter().zip(limits.iter()) {
            assert!(v >= lo && v <= hi);
        }
    }
}
