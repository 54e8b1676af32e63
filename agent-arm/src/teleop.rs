//! Operator mapping for the arm side: jogs the end-effector target in the arm base frame.
//!
//! Keyboard: `w`/`s` x +/-, `a`/`d` y +/-, `r`/`f` z +/- (1 cm per press), `q`/`e` yaw +/- (0.05 rad),
//! space toggles the gripper. Gamepad: left stick x/y, right stick y z, right stick x yaw (velocity), A toggles
//! the gripper. Script channels: `x y z yaw gripper` (absolute; yaw relative to the starting orientation) and
//! `qx qy qz qw`, an absolute orientation in the arm base frame as a 6-DoF device (a VR controller, a tracked
//! hand, a simulated operator) gives it; yaw then turns about z on top of it.

use falcon_agent::teleop::{Axis, TeleopEvent};
use falcon_agent::TeleopMapping;
use falcon_common::msg::Pose;
use falcon_robot::ArmAction;

use crate::side::ArmSide;

pub const CHANNELS: [&str; 9] = ["x", "y", "z", "yaw", "gripper", "qx", "qy", "qz", "qw"];
const JOG: f32 = 0.01;
const YAW_JOG: f32 = 0.05;
const STICK_SPEED: f32 = 0.15;
const STICK_YAW_SPEED: f32 = 0.8;

pub struct ArmTeleop {
    /// Orientation when teleop started; yaw is applied on top of it.
    start: Option<Pose>,
    /// The orientation yaw turns (the start's until the operator sets one), and the last one of unit length
    /// (a quaternion is set one component at a time; a degenerate one keeps the last good orientation).
    orientation: [f32; 4],
    valid_orientation: [f32; 4],
    position: [f32; 3],
    yaw: f32,
    gripper: f32,
    gripper_range: [f32; 2],
    /// Stick velocities [x, y, z, yaw], integrated each tick.
    rates: [f32; 4],
}

impl ArmTeleop {
    pub fn new(gripper_range: [f32; 2]) -> Self {
        Self {
            start: None,
            orientation: [0.0, 0.0, 0.0, 1.0],
            valid_orientation: [0.0, 0.0, 0.0, 1.0],
            position: [0.0; 3],
            yaw: 0.0,
            gripper: gripper_range[1],
            gripper_range,
            rates: [0.0; 4],
        }
    }

    /// Starts from the measured pose the first time one is known.
    pub fn seed(&mut self, current: ArmAction) {
        if self.start.is_none() {
            self.start = Some(current.pose);
            self.orientation = current.pose.orientation;
            self.valid_orientation = current.pose.orientation;
            self.position = current.pose.position;
            self.gripper = current.gripper;
        }
    }

    pub fn apply(&mut self, event: &TeleopEvent) -> bool {
        match event {
            TeleopEvent::Key(k) => match k {
                'w' => self.position[0] += JOG,
                's' => self.position[0] -= JOG,
                'a' => self.position[1] += JOG,
                'd' => self.position[1] -= JOG,
                'r' => self.position[2] += JOG,
                'f' => self.position[2] -= JOG,
                'q' => self.yaw += YAW_JOG,
                'e' => self.yaw -= YAW_JOG,
                ' ' => {
                    let [closed, open] = self.gripper_range;
                    self.gripper = if self.gripper > (closed + open) / 2.0 { closed } else { open };
                }
                _ => {}
            },
            TeleopEvent::Axis(axis, v) => match axis {
                Axis::LeftY => self.rates[0] = v * STICK_SPEED,
                Axis::LeftX => self.rates[1] = -v * STICK_SPEED,
                Axis::RightY => self.rates[2] = v * STICK_SPEED,
                Axis::RightX => self.rates[3] = -v * STICK_YAW_SPEED,
                Axis::DPadX | Axis::DPadY => {}
            },
            TeleopEvent::Set(name, v) => match name.as_str() {
                "x" => self.position[0] = *v,
                "y" => self.position[1] = *v,
                "z" => self.position[2] = *v,
                "yaw" => self.yaw = *v,
                "gripper" => self.gripper = *v,
                "qx" => self.orientation[0] = *v,
                "qy" => self.orientation[1] = *v,
                "qz" => self.orientation[2] = *v,
                "qw" => self.orientation[3] = *v,
                _ => return false,
            },
            TeleopEvent::EStop(_) | TeleopEvent::Engage(_) | TeleopEvent::ToggleEngage | TeleopEvent::Quit => {}
        }
        true
    }

    /// The target after integrating stick rates over `dt`; None until seeded with a measured pose.
    pub fn target(&mut self, dt: f32) -> Option<ArmAction> {
        self.start?;
        for i in 0..3 {
            self.position[i] += self.rates[i] * dt;
        }
        self.yaw += self.rates[3] * dt;
        let norm = self.orientation.iter().map(|q| q * q).sum::<f32>().sqrt();
        if norm > 0.5 {
            self.valid_orientation = self.orientation.map(|q| q / norm);
        }
        let pose = Pose { position: self.position, orientation: self.valid_orientation }.rotated_about_z(self.yaw);
        Some(ArmAction { pose, gripper: self.gripper })
    }
}

impl TeleopMapping<ArmSide> for ArmTeleop {
    fn seed(&mut self, current: ArmAction) {
        ArmTeleop::seed(self, current);
    }

    fn apply(&mut self, event: &TeleopEvent) -> bool {
        ArmTeleop::apply(self, event)
    }

    fn goal(&mut self, dt: f32) -> Option<ArmAction> {
        self.target(dt)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn jogs_from_the_measured_pose() {
        let mut t = ArmTeleop::new([0.0, 0.08]);
        assert!(t.target(0.01).is_none());
        let start = Pose { position: [0.3, 0.0, 0.2], orientation: [0.0, 0.0, 0.0, 1.0] };
        t.seed(ArmAction { pose: start, gripper: 0.08 });
        t.apply(&TeleopEvent::Key('w'));
        t.apply(&TeleopEvent::Key('q'));
        t.apply(&TeleopEvent::Key(' '));
        let a = t.target(0.01).unwrap();
        assert!((a.pose.position[0] - 0.31).abs() < 1e-6);
        assert!((start.angle_to(&a.pose) - 0.05).abs() < 1e-4);
        assert_eq!(a.gripper, 0.0);
        assert!(!t.apply(&TeleopEvent::Set("vx".into(), 1.0)));
    }

    #[test]
    fn an_absolute_orientation_replaces_the_start_and_a_degenerate_one_is_ignored() {
        let mut t = ArmTeleop::new([0.0, 0.08]);
        let start = Pose { position: [0.3, 0.0, 0.2], orientation: [0.0, 0.0, 0.0, 1.0] };
        t.seed(ArmAction { pose: start, gripper: 0.08 });
        // 90 degrees about y, given unnormalised (a device's quaternion drifts off unit length).
        let h = std::f32::consts::FRAC_1_SQRT_2 * 2.0;
        for (name, v) in [("qx", 0.0), ("qy", h), ("qz", 0.0), ("qw", h)] {
            assert!(t.apply(&TeleopEvent::Set(name.into(), v)));
        }
        let a = t.target(0.01).unwrap();
        let expected = [0.0, std::f32::consts::FRAC_1_SQRT_2, 0.0, std::f32::consts::FRAC_1_SQRT_2];
        assert!(a.pose.orientation.iter().zip(expected).all(|(q, e)| (q - e).abs() < 1e-5), "{:?}", a.pose);
        for name in ["qx", "qy", "qz", "qw"] {
            t.apply(&TeleopEvent::Set(name.into(), 0.0));
        }
        assert_eq!(t.target(0.01).unwrap().pose.orientation, a.pose.orientation, "a zero quaternion keeps the last");
    }
}
