//! Every Zenoh key expression of the system, spelled once. Nothing else in the code base builds a key string.
//!
//! Layout: `falcon/{robot}/{topic}`, liveliness tokens under `falcon/{robot}/alive/{role}`.

use std::fmt;

use crate::codec::MessageKind;
use crate::msg::Camera;

/// The programs of the system; each holds a liveliness token under its role name.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
pub enum Role {
    Coordinator,
    AgentArm,
    AgentBase,
    TeleopArm,
    TeleopBase,
    Simulator,
    Recorder,
    Tool,
}

impl Role {
    pub fn name(self) -> &'static str {
        match self {
            Role::Coordinator => "coordinator",
            Role::AgentArm => "agent-arm",
            Role::AgentBase => "agent-base",
            Role::TeleopArm => "teleop-arm",
            Role::TeleopBase => "teleop-base",
            Role::Simulator => "sim",
            Role::Recorder => "recorder",
            Role::Tool => "tool",
        }
    }
}

impl fmt::Display for Role {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// Key expressions for one robot namespace.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Keys {
    root: String,
}

#[derive(Debug, thiserror::Error)]
#[error("robot name `{0}` is not a valid namespace: use 1-64 characters from [A-Za-z0-9_-]")]
pub struct BadRobotName(pub String);

impl Keys {
    pub fn new(robot: &str) -> Result<Self, BadRobotName> {
        let valid = !robot.is_empty()
            && robot.len() <= 64
            && robot.chars().all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-');
        if !valid {
            return Err(BadRobotName(robot.to_string()));
        }
        Ok(Self { root: format!("falcon/{robot}") })
    }

    fn key(&self, topic: &str) -> String {
        format!("{}/{topic}", self.root)
    }

    pub fn latent(&self) -> String {
        self.key("latent")
    }
    pub fn camera(&self, camera: Camera) -> String {
        self.key(&format!("cam/{}", camera.name()))
    }
    pub fn arm_state(&self) -> String {
        self.key("arm/state")
    }
    pub fn base_state(&self) -> String {
        self.key("base/state")
    }
    /// `a_quad` from the base side (agent or teleop) to the LLC.
    pub fn base_cmd(&self) -> String {
        self.key("base/cmd")
    }
    /// End-effector setpoints from the arm side's 100 Hz interpolator.
    pub fn arm_target(&self) -> String {
        self.key("arm/target")
    }
    pub fn arm_joint_cmd(&self) -> String {
        self.key("arm/joint_cmd")
    }
    pub fn base_joint_cmd(&self) -> String {
        self.key("base/joint_cmd")
    }
    pub fn clock(&self) -> String {
        self.key("clock")
    }
    pub fn estop(&self) -> String {
        self.key("estop")
    }
    pub fn episode(&self) -> String {
        self.key("episode")
    }
    /// What an operator sends the arm side while watching or driving it (`falcon teleop --side arm`).
    pub fn arm_operator(&self) -> String {
        self.key("arm/operator")
    }
    pub fn base_operator(&self) -> String {
        self.key("base/operator")
    }
    /// The arm side's own episode events (an operator taking it over or handing it back), beside the shared
    /// `episode` key, which only the simulator or an evaluator writes: no agent hears the other's.
    pub fn arm_episode(&self) -> String {
        self.key("episode/arm")
    }
    pub fn base_episode(&self) -> String {
        self.key("episode/base")
    }
    /// Who drives the arm side, its safety state and last command (the operator's view reads it).
    pub fn arm_status(&self) -> String {
        self.key("arm/status")
    }
    pub fn base_status(&self) -> String {
        self.key("base/status")
    }
    pub fn alive(&self, role: Role) -> String {
        self.key(&format!("alive/{}", role.name()))
    }
    pub fn alive_any(&self) -> String {
        self.key("alive/*")
    }
    /// Per-program introspection queryable: declared keys and drop counters (used by tests and `falcon status`).
    pub fn introspect(&self, role: Role) -> String {
        self.key(&format!("introspect/{}", role.name()))
    }
    pub fn introspect_any(&self) -> String {
        self.key("introspect/*")
    }
    /// Every data key of this robot (tools such as the recorder subscribe to it).
    pub fn all(&self) -> String {
        self.key("**")
    }

    /// All data keys that carry wire messages, for tools that must touch every one (garbage tests, recorder).
    pub fn data_keys(&self) -> Vec<String> {
        let mut keys = vec![
            self.latent(),
            self.arm_state(),
            self.base_state(),
            self.base_cmd(),
            self.arm_target(),
            self.arm_joint_cmd(),
            self.base_joint_cmd(),
            self.clock(),
            self.estop(),
            self.episode(),
            self.arm_episode(),
            self.base_episode(),
            self.arm_operator(),
            self.base_operator(),
            self.arm_status(),
            self.base_status(),
        ];
        keys.extend(Camera::ALL.iter().map(|&c| self.camera(c)));
        keys
    }

    /// The message kind a data key of this robot carries, or None for keys outside [`data_keys`](Self::data_keys).
    pub fn kind_of(&self, key: &str) -> Option<MessageKind> {
        let topic = key.strip_prefix(self.root.as_str())?.strip_prefix('/')?;
        Some(match topic {
            "latent" => MessageKind::Latent,
            "arm/state" => MessageKind::ArmState,
            "base/state" => MessageKind::BaseState,
            "base/cmd" => MessageKind::BaseCommand,
            "arm/target" => MessageKind::ArmTarget,
            "arm/joint_cmd" => MessageKind::ArmJointCommand,
            "base/joint_cmd" => MessageKind::LegJointCommand,
            "clock" => MessageKind::Clock,
            "estop" => MessageKind::EStop,
            "episode" | "episode/arm" | "episode/base" => MessageKind::Episode,
            "arm/operator" | "base/operator" => MessageKind::OperatorInput,
            "arm/status" | "base/status" => MessageKind::SideStatus,
            _ if Camera::ALL.iter().any(|&c| self.camera(c) == key) => MessageKind::CameraFrame,
            _ => return None,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_live_under_the_robot_namespace() {
        let k = Keys::new("go2-lab").unwrap();
        assert_eq!(k.latent(), "falcon/go2-lab/latent");
        assert_eq!(k.camera(Camera::Wrist), "falcon/go2-lab/cam/wrist");
        assert_eq!(k.alive(Role::AgentArm), "falcon/go2-lab/alive/agent-arm");
        assert!(k.data_keys().iter().all(|key| key.starts_with("falcon/go2-lab/")));
    }

    #[test]
    fn every_data_key_has_a_kind_and_other_keys_none() {
        let k = Keys::new("go2").unwrap();
        for key in k.data_keys() {
            assert!(k.kind_of(&key).is_some(), "{key} has no kind");
        }
        assert_eq!(k.kind_of(&k.latent()), Some(MessageKind::Latent));
        assert_eq!(k.kind_of(&k.base_joint_cmd()), Some(MessageKind::LegJointCommand));
        assert_eq!(k.kind_of(&k.camera(Camera::Wrist)), Some(MessageKind::CameraFrame));
        assert_eq!(k.kind_of(&k.episode()), Some(MessageKind::Episode));
        assert_eq!(k.kind_of(&k.alive(Role::Recorder)), None);
        assert_eq!(k.kind_of("falcon/go2/cam/nope"), None);
        assert_eq!(k.kind_of(&Keys::new("other").unwrap().latent()), None);
        assert_eq!(k.kind_of("falcon/go2latent"), None);
    }

    #[test]
    fn wildcard_and_separator_robot_names_are_refused() {
        for bad in ["", "a/b", "*", "a b", "**", &"x".repeat(65)] {
            assert!(Keys::new(bad).is_err(), "{bad:?} accepted");
        }
    }
}
