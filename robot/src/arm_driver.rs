//! The arm driver: the one path every end-effector target takes, from the policy or from teleop.
//! Clamps to the workspace box, interpolates towards the goal at bounded speed on the 100 Hz loop, and in
//! safe-stop holds the current set-point.

use falcon_common::config::ArmLimits;
use falcon_common::limits::clamp_arm;
use falcon_common::msg::{ArmState, ArmTarget, CommandSource};
use falcon_common::safety::SafetyState;

use crate::ArmAction;

/// Gripper opening speed of the interpolator, m/s.
const GRIPPER_SPEED: f32 = 0.2;

pub struct ArmDriver {
    limits: ArmLimits,
    /// Where the interpolator is now; seeded from the first measured state.
    setpoint: Option<ArmAction>,
    goal: Option<(ArmAction, CommandSource)>,
    seq: u64,
    pub clamped: u64,
    pub rejected: u64,
}

impl ArmDriver {
    pub fn new(limits: ArmLimits) -> Self {
        Self { limits, setpoint: None, goal: None, seq: 0, clamped: 0, rejected: 0 }
    }

    pub fn observe(&mut self, state: &ArmState) {
        if self.setpoint.is_none() {
            self.setpoint = Some(ArmAction { pose: state.ee_pose, gripper: state.gripper });
        }
    }

    pub fn setpoint(&self) -> Option<ArmAction> {
        self.setpoint
    }

    /// Sets the goal; invalid poses are rejected (previous goal kept), out-of-box ones clamped.
    pub fn set_goal(&mut self, action: ArmAction, source: CommandSource) {
        let target = ArmTarget { seq: 0, stamp_ns: 0, source, pose: action.pose, gripper: action.gripper };
        if let Err(e) = target.validate() {
            self.rejected += 1;
            tracing::warn!("rejected arm goal: {e}");
            return;
        }
        let (clamped, changed) = clamp_arm(&target, &self.limits);
        if changed {
            self.clamped += 1;
        }
        self.goal = Some((ArmAction { pose: clamped.pose, gripper: clamped.gripper }, source));
    }

    pub fn has_goal(&self) -> bool {
        self.goal.is_some()
    }

    pub fn clear_goal(&mut self) {
        self.goal = None;
    }

    /// Forgets the set-point and the goal: the next measured state seeds the interpolator again.
    pub fn reset(&mut self) {
        self.setpoint = None;
        self.goal = None;
    }

    /// Advances the interpolator by `dt` seconds and returns this tick's set-point (None before any state).
    pub fn step(&mut self, safety: SafetyState, dt: f32, stamp_ns: u64) -> Option<ArmTarget> {
        let current = self.setpoint?;
        self.seq += 1;
        let (next, source) = match (safety, self.goal) {
            (SafetyState::Running, Some((goal, source))) => (self.towards(current, goal, dt), source),
            _ => (current, CommandSource::SafetyHold),
        };
        self.setpoint = Some(next);
        Some(ArmTarget { seq: self.seq, stamp_ns, source, pose: next.pose, gripper: next.gripper })
    }

    fn towards(&self, from: ArmAction, goal: ArmAction, dt: f32) -> ArmAction {
        let dist = from.pose.distance(&goal.pose);
        let angle = from.pose.angle_to(&goal.pose);
        // One fraction for translation and rotation, so the motion stays on a straight, coordinated path.
        let mut t: f32 = 1.0;
        if dist > 0.0 {
            t = t.min(self.limits.max_linear_speed * dt / dist);
        }
        if angle > 1e-6 {
            t = t.min(self.limits.max_angular_speed * dt / angle);
        }
        let dg = (goal.gripper - from.gripper).clamp(-GRIPPER_SPEED * dt, GRIPPER_SPEED * dt);
        ArmAction { pose: from.pose.interpolate(&goal.pose, t), gripper: from.gripper + dg }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use falcon_common::msg::Pose;

    fn state(x: f32) -> ArmState {
        ArmState {
            seq: 0,
            stamp_ns: 0,
            ee_pose: Pose { position: [x, 0.0, 0.2], orientation: [0.0, 0.0, 0.0, 1.0] },
            joint_positions: [0.0; 6],
            gripper: 0.04,
        }
    }

    #[test]
    fn interpolates_at_bounded_speed_and_holds_in_safe_stop() {
        let limits = ArmLimits::default();
        let mut d = ArmDriver::new(limits.clone());
        assert!(d.step(SafetyState::Running, 0.01, 0).is_none(), "no set-point before a state");
        d.observe(&state(0.3));
        let goal = Pose { position: [0.5, 0.0, 0.2], orientation: [0.0, 0.0, 0.0, 1.0] };
        d.set_goal(ArmAction { pose: goal, gripper: 0.04 }, CommandSource::Policy);
        let a = d.step(SafetyState::Running, 0.01, 1).unwrap();
        assert!((a.pose.position[0] - (0.3 + limits.max_linear_speed * 0.01)).abs() < 1e-5);
        let held = d.step(SafetyState::SafeStop, 0.01, 2).unwrap();
        assert_eq!(held.source, CommandSource::SafetyHold);
        assert_eq!(held.pose.position, a.pose.position, "holds where it is");
        for _ in 0..100 {
            d.step(SafetyState::Running, 0.01, 3);
        }
        assert!(d.setpoint().unwrap().pose.distance(&goal) < 1e-5, "reaches the goal after resuming");
    }

    #[test]
    fn a_reset_reseeds_the_set_point_from_the_next_state() {
        let mut d = ArmDriver::new(ArmLimits::default());
        d.observe(&state(0.3));
        let goal = Pose { position: [0.5, 0.0, 0.2], orientation: [0.0, 0.0, 0.0, 1.0] };
        d.set_goal(ArmAction { pose: goal, gripper: 0.07 }, CommandSource::Policy);
        d.step(SafetyState::Running, 0.01, 1);
        d.reset();
        assert!(!d.has_goal() && d.setpoint().is_none());
        assert!(d.step(SafetyState::Running, 0.01, 2).is_none(), "nothing to command before a new state");
        d.observe(&state(0.1));
        let held = d.step(SafetyState::Running, 0.01, 3).unwrap();
        assert_eq!((held.pose.position[0], held.gripper), (0.1, 0.04), "held where the new episode starts");
        assert_eq!(held.source, CommandSource::SafetyHold);
    }

    #[test]
    fn out_of_box_goal_is_clamped_and_bad_quaternion_rejected() {
        let limits = ArmLimits::default();
        let mut d = ArmDriver::new(limits.clone());
        d.observe(&state(0.3));
        let far = Pose { position: [5.0, 0.0, 0.2], orientation: [0.0, 0.0, 0.0, 1.0] };
        d.set_goal(ArmAction { pose: far, gripper: 0.5 }, CommandSource::Teleop);
        assert_eq!(d.clamped, 1);
        let bad = Pose { position: [0.3, 0.0, 0.2], orientation: [0.0, 0.0, 0.0, 0.0] };
        d.set_goal(ArmAction { pose: bad, gripper: 0.0 }, CommandSource::Policy);
        assert_eq!(d.rejected, 1);
        for _ in 0..1000 {
            d.step(SafetyState::Running, 0.01, 0);
        }
        let sp = d.setpoint().unwrap();
        assert_eq!(sp.pose.position[0], limits.workspace_max[0]);
        assert_eq!(sp.gripper, limits.gripper[1]);
    }
}
