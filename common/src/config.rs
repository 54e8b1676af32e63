//! Configuration: one TOML file shared by every program, each reading its own section.
//!
//! Unknown fields are refused with the field's name (serde `deny_unknown_fields`), and values are checked
//! after parsing, naming the dotted path of the bad field. `--print-config` prints the effective file.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::msg::Camera;

#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("cannot read config {path}: {source}")]
    Read { path: PathBuf, source: std::io::Error },
    #[error("config {path}: {message}")]
    Parse { path: PathBuf, message: String },
    #[error("config field `{field}`: {reason}")]
    Invalid { field: String, reason: String },
}

fn invalid(field: &str, reason: impl Into<String>) -> ConfigError {
    ConfigError::Invalid { field: field.to_string(), reason: reason.into() }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FalconConfig {
    /// Robot namespace: every key lives under `falcon/{robot}/`.
    pub robot: String,
    pub zenoh: ZenohConfig,
    pub clock: ClockConfig,
    pub safety: SafetyConfig,
    pub limits: Limits,
    pub rates: Rates,
    pub coordinator: CoordinatorSection,
    pub agent_arm: AgentSection,
    pub agent_base: AgentSection,
    /// Where each camera's frames come from (default: the native FALCON keys).
    pub cameras: CameraSources,
    /// The learned low-level locomotion controller (legs).
    pub llc: LlcSection,
    /// The simulator (the embedded default robot).
    pub sim: SimSection,
}

impl Default for FalconConfig {
    fn default() -> Self {
        Self {
            robot: "falcon".into(),
            zenoh: ZenohConfig::default(),
            clock: ClockConfig::default(),
            safety: SafetyConfig::default(),
            limits: Limits::default(),
            rates: Rates::default(),
            coordinator: CoordinatorSection::default(),
            agent_arm: AgentSection::default(),
            agent_base: AgentSection::default(),
            cameras: CameraSources::default(),
            llc: LlcSection::default(),
            sim: SimSection::default(),
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ZenohMode {
    Peer,
    Client,
    Router,
}

/// How this program's Zenoh session joins the network.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ZenohConfig {
    /// `peer` (direct links), `client` (through a router) or `router`.
    pub mode: ZenohMode,
    /// Endpoints to listen on, e.g. `tcp/0.0.0.0:7447`. Empty: Zenoh's default for the mode.
    pub listen: Vec<String>,
    /// Endpoints to connect to, e.g. `tcp/192.168.1.10:7447` (the router or a peer).
    pub connect: Vec<String>,
    /// Multicast scouting finds peers on the LAN automatically; off by default so deployments are explicit.
    pub multicast_scouting: bool,
    /// A full Zenoh json5 config (TLS, access control, ...). Fields above, when set, override it.
    pub config_file: Option<PathBuf>,
}

impl Default for ZenohConfig {
    fn default() -> Self {
        Self { mode: ZenohMode::Peer, listen: vec![], connect: vec![], multicast_scouting: false, config_file: None }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ClockSource {
    /// Wall-clock time (real robot, real-time simulator).
    Wall,
    /// Simulated time from the `clock` key (lockstep simulator), like ROS `use_sim_time`.
    Sim,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ClockConfig {
    pub source: ClockSource,
    /// When a chunk asked for on a simulated clock (lockstep, in-process evaluation) lands; a wall clock
    /// lands it when inference ends.
    pub sim_inference: SimInference,
}

impl Default for ClockConfig {
    fn default() -> Self {
        Self { source: ClockSource::Wall, sim_inference: SimInference::InTick }
    }
}

/// When a policy's chunk lands on a simulated clock.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SimInference {
    /// In the tick that asked: simulated time stands still while the policy thinks, so a plan acts on the tick
    /// of its observation (no latency).
    #[default]
    InTick,
    /// At the next policy tick, as a wall clock lands it when inference takes less than a tick (the deployed
    /// agents: 21-39 ms against 100 ms): a plan acts from the tick after its observation, as deployed.
    NextTick,
}

impl SimInference {
    /// The config's spelling.
    pub fn name(self) -> &'static str {
        match self {
            SimInference::InTick => "in-tick",
            SimInference::NextTick => "next-tick",
        }
    }

    pub fn parse(name: &str) -> anyhow::Result<SimInference> {
        match name {
            "in-tick" => Ok(SimInference::InTick),
            "next-tick" => Ok(SimInference::NextTick),
            _ => anyhow::bail!("unknown inference timing `{name}`: in-tick or next-tick"),
        }
    }
}

/// Watchdog timeouts (DESIGN.md, safety behaviour).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SafetyConfig {
    /// `z_t` older than this puts both agents in safe-stop.
    pub latent_timeout_ms: u64,
    /// An agent's own camera older than this puts it in safe-stop.
    pub camera_timeout_ms: u64,
    /// Own proprioception older than this puts the agent in safe-stop.
    pub state_timeout_ms: u64,
    /// Whether agents require `z_t` at all (false for the no-coordinator baselines and ablations).
    pub require_latent: bool,
    /// An operator who took a side over and has been silent this long (or lost its liveliness token) loses it.
    pub operator_timeout_ms: u64,
    /// After an operator lets go, the side holds its pose this long before its policy drives again.
    pub handback_hold_ms: u64,
}

impl Default for SafetyConfig {
    fn default() -> Self {
        Self {
            latent_timeout_ms: 300,
            camera_timeout_ms: 300,
            state_timeout_ms: 300,
            require_latent: true,
            operator_timeout_ms: 500,
            handback_hold_ms: 500,
        }
    }
}

#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Limits {
    pub base: BaseLimits,
    pub arm: ArmLimits,
}

/// Command limits for `a_quad`, each `[min, max]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BaseLimits {
    /// Forward velocity, m/s.
    pub vx: [f32; 2],
    /// Lateral velocity, m/s.
    pub vy: [f32; 2],
    /// Yaw rate, rad/s.
    pub wz: [f32; 2],
    /// Body pitch, rad.
    pub pitch: [f32; 2],
    /// Body height, m.
    pub height: [f32; 2],
    /// Height held when nothing else is known (startup before the first base state).
    pub nominal_height: f32,
}

impl Default for BaseLimits {
    fn default() -> Self {
        Self {
            vx: [-0.5, 0.8],
            vy: [-0.4, 0.4],
            wz: [-1.0, 1.0],
            pitch: [-0.35, 0.35],
            height: [0.20, 0.36],
            nominal_height: 0.30,
        }
    }
}

/// Arm limits: the workspace box in the arm base frame and the interpolator's speeds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ArmLimits {
    pub workspace_min: [f32; 3],
    pub workspace_max: [f32; 3],
    /// Gripper opening `[min, max]` in metres.
    pub gripper: [f32; 2],
    /// Largest end-effector speed the 100 Hz interpolator commands, m/s.
    pub max_linear_speed: f32,
    /// Largest end-effector rotation speed, rad/s.
    pub max_angular_speed: f32,
}

impl Default for ArmLimits {
    fn default() -> Self {
        Self {
            workspace_min: [-0.10, -0.55, -0.45],
            workspace_max: [0.65, 0.55, 0.60],
            gripper: [0.0, 0.08],
            max_linear_speed: 0.6,
            max_angular_speed: 2.0,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Rates {
    /// Diffusion-policy tick of both agents, Hz (paper: 10 Hz).
    pub policy_hz: f64,
    /// Arm end-effector interpolation and joint-command rate, Hz.
    pub arm_driver_hz: f64,
    /// Rate at which the base side sends `a_quad` to the LLC, Hz.
    pub base_cmd_hz: f64,
    /// Rate at which the coordinator publishes `z_t`, Hz (at least 10).
    pub latent_hz: f64,
}

impl Default for Rates {
    fn default() -> Self {
        Self { policy_hz: 10.0, arm_driver_hz: 100.0, base_cmd_hz: 50.0, latent_hz: 10.0 }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CoordinatorSection {
    /// Coordinator checkpoint directory (adapter + phase head + CLIP reference).
    pub model: Option<PathBuf>,
    /// Task whose instruction and phases the coordinator encodes: a shipped id (`t1`, `t2`) or a task file path.
    pub task: String,
}

impl Default for CoordinatorSection {
    fn default() -> Self {
        Self { model: None, task: "t1".into() }
    }
}

#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AgentSection {
    /// Policy checkpoint directory of this agent.
    pub policy: Option<PathBuf>,
    /// Robot description (URDF) for this agent's kinematics; default: the embedded simulator robot.
    pub urdf: Option<PathBuf>,
}

/// How the simulated base follows `a_quad`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SimBase {
    /// A model of an LLC's measured tracking: first-order lag, per-episode scale and bias errors, drift.
    #[default]
    Tracking,
    /// The legged simulation (12 PD-driven joints on rapier3d) driven by the learned controller `llc.policy`.
    Legged,
}

#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimSection {
    pub base: SimBase,
}

/// The low-level locomotion controller (paper Sec. IV-C): its rates, the PD gains and joint offsets its actions
/// are relative to, and its protections. A checkpoint records the gains, offsets and action scale it was
/// trained with; the controller refuses to run it with others.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LlcSection {
    /// Actor checkpoint directory (`llc.json` + `model.safetensors`); default: the one shipped under `llc/`.
    pub policy: Option<PathBuf>,
    /// Policy rate, Hz (paper: 50).
    pub policy_hz: f64,
    /// Joint command rate, Hz (paper: 200); a whole multiple of `policy_hz`: each policy output is linearly
    /// interpolated over `joint_hz / policy_hz` joint cycles.
    pub joint_hz: f64,
    /// PD gains of the joint position targets, N m/rad and N m s/rad (the embedded robot, with the arm on its
    /// back, stands level at 80 / 2 in the legged simulation and tips onto its nose at 20 / 0.5).
    pub kp: f32,
    pub kd: f32,
    /// Radians of joint offset per unit of policy action.
    pub action_scale: f32,
    /// Policy actions are clipped to +-this before scaling.
    pub action_clip: f32,
    /// Joint offsets a zero action holds, in `LEG_JOINT_NAMES` order; default: the robot model's standing pose.
    pub default_joint_offsets: Option<[f32; 12]>,
    /// The body counts as fallen once its tilt from upright (from the projected gravity) passes this, degrees;
    /// the controller then goes to damping mode (zero stiffness, `damping_kd`) until it is reset.
    pub fall_tilt_deg: f32,
    pub damping_kd: f32,
    /// An `a_quad` older than this is replaced by standing still at the nominal height (watchdog).
    pub command_timeout_ms: u64,
}

impl Default for LlcSection {
    fn default() -> Self {
        Self {
            policy: None,
            policy_hz: 50.0,
            joint_hz: 200.0,
            kp: 80.0,
            kd: 2.0,
            action_scale: 0.25,
            action_clip: 4.0,
            default_joint_offsets: None,
            fall_tilt_deg: 60.0,
            damping_kd: 2.0,
            command_timeout_ms: 250,
        }
    }
}

impl LlcSection {
    /// Joint cycles per policy step.
    pub fn substeps(&self) -> usize {
        (self.joint_hz / self.policy_hz).round() as usize
    }

    fn validate(&self) -> Result<(), ConfigError> {
        for (field, hz) in [("llc.policy_hz", self.policy_hz), ("llc.joint_hz", self.joint_hz)] {
            if !(hz.is_finite() && hz > 0.0 && hz <= 10_000.0) {
                return Err(invalid(field, format!("{hz} outside (0, 10000]")));
            }
        }
        let ratio = self.joint_hz / self.policy_hz;
        if ratio < 1.0 || (ratio - ratio.round()).abs() > 1e-9 {
            return Err(invalid(
                "llc.joint_hz",
                format!("{} Hz is not a whole multiple of llc.policy_hz", self.joint_hz),
            ));
        }
        for (field, v) in [
            ("llc.kp", self.kp),
            ("llc.kd", self.kd),
            ("llc.damping_kd", self.damping_kd),
            ("llc.action_scale", self.action_scale),
            ("llc.action_clip", self.action_clip),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(invalid(field, format!("{v} must be finite and non-negative")));
            }
        }
        if !(self.fall_tilt_deg.is_finite() && self.fall_tilt_deg > 0.0 && self.fall_tilt_deg < 180.0) {
            return Err(invalid("llc.fall_tilt_deg", format!("{} outside (0, 180)", self.fall_tilt_deg)));
        }
        if self.default_joint_offsets.is_some_and(|q| q.iter().any(|v| !v.is_finite())) {
            return Err(invalid("llc.default_joint_offsets", "must be finite"));
        }
        if self.command_timeout_ms == 0 || self.command_timeout_ms > 60_000 {
            return Err(invalid("llc.command_timeout_ms", format!("{} outside 1..=60000", self.command_timeout_ms)));
        }
        Ok(())
    }
}

/// Per-camera frame sources, `[cameras.wrist]`, `[cameras.body]`, `[cameras.head]` (docs/ros2-cameras.md).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CameraSources {
    pub wrist: CameraSource,
    pub body: CameraSource,
    pub head: CameraSource,
}

impl CameraSources {
    pub fn get(&self, camera: Camera) -> &CameraSource {
        match camera {
            Camera::Wrist => &self.wrist,
            Camera::Body => &self.body,
            Camera::Head => &self.head,
        }
    }

    fn validate(&self) -> Result<(), ConfigError> {
        Camera::ALL.iter().try_for_each(|&c| self.get(c).validate(c))
    }
}

#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum CameraSourceKind {
    /// FALCON `CameraFrame`s on `falcon/{robot}/cam/{camera}` (simulator, FALCON camera drivers).
    #[default]
    Native,
    /// ROS 2 `sensor_msgs/msg/Image` CDR payloads bridged onto Zenoh.
    Ros2,
}

/// How a ROS 2 topic reaches Zenoh, which decides its key.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RosBridge {
    /// zenoh-bridge-ros2dds: the key is the topic name without its leading slash.
    Ros2dds,
    /// rmw_zenoh: `<domain_id>/<topic>/sensor_msgs::msg::dds_::Image_/<type hash>`.
    RmwZenoh,
}

/// One camera's source. For `source = "ros2"` give either `key` (the Zenoh key expression as is) or `topic`
/// (the ROS topic; its key follows `bridge`, default ros2dds, and `domain_id` for rmw_zenoh, default 0).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CameraSource {
    pub source: CameraSourceKind,
    pub key: Option<String>,
    pub topic: Option<String>,
    pub bridge: Option<RosBridge>,
    pub domain_id: Option<u32>,
}

impl CameraSource {
    /// The Zenoh key expression this camera is subscribed on.
    pub fn zenoh_key(&self, keys: &crate::keys::Keys, camera: Camera) -> String {
        match (self.source, &self.key, &self.topic) {
            (CameraSourceKind::Native, _, _) => keys.camera(camera),
            (CameraSourceKind::Ros2, Some(key), _) => key.clone(),
            (CameraSourceKind::Ros2, None, topic) => {
                let topic = topic.as_deref().unwrap_or_default();
                match self.bridge.unwrap_or(RosBridge::Ros2dds) {
                    RosBridge::Ros2dds => crate::msg::ros2dds_key(topic),
                    RosBridge::RmwZenoh => crate::msg::rmw_zenoh_image_key(self.domain_id.unwrap_or(0), topic),
                }
            }
        }
    }

    fn validate(&self, camera: Camera) -> Result<(), ConfigError> {
        let field = |name: &str| format!("cameras.{}.{name}", camera.name());
        if self.source == CameraSourceKind::Native {
            for (name, set) in [
                ("key", self.key.is_some()),
                ("topic", self.topic.is_some()),
                ("bridge", self.bridge.is_some()),
                ("domain_id", self.domain_id.is_some()),
            ] {
                if set {
                    return Err(invalid(&field(name), "only meaningful with source = \"ros2\""));
                }
            }
            return Ok(());
        }
        match (&self.key, &self.topic) {
            (Some(_), Some(_)) => return Err(invalid(&field("key"), "give either `key` or `topic`, not both")),
            (None, None) => return Err(invalid(&field("topic"), "source = \"ros2\" needs a `topic` or a `key`")),
            (Some(key), None) => {
                if self.bridge.is_some() || self.domain_id.is_some() {
                    return Err(invalid(&field("key"), "an explicit key takes no `bridge` or `domain_id`"));
                }
                if key.starts_with('/') {
                    return Err(invalid(&field("key"), "Zenoh keys have no leading '/': drop it"));
                }
                zenoh::key_expr::KeyExpr::try_from(key.as_str())
                    .map_err(|e| invalid(&field("key"), format!("`{key}` is not a Zenoh key expression: {e}")))?;
            }
            (None, Some(topic)) => {
                check_ros_topic(topic).map_err(|reason| invalid(&field("topic"), reason))?;
                if self.domain_id.is_some() && self.bridge != Some(RosBridge::RmwZenoh) {
                    return Err(invalid(&field("domain_id"), "only used with bridge = \"rmw_zenoh\""));
                }
            }
        }
        Ok(())
    }
}

/// A fully qualified ROS 2 topic name without substitutions: `/`-separated tokens of `[A-Za-z0-9_]`, none
/// empty and none starting with a digit.
fn check_ros_topic(topic: &str) -> Result<(), String> {
    let name = topic.strip_prefix('/').unwrap_or(topic);
    if name.is_empty() || name.len() > 256 {
        return Err(format!("`{topic}` must be 1-256 characters"));
    }
    for token in name.split('/') {
        let ok = token.chars().next().is_some_and(|c| c.is_ascii_alphabetic() || c == '_')
            && token.chars().all(|c| c.is_ascii_alphanumeric() || c == '_');
        if !ok {
            return Err(format!(
                "`{topic}` is not a ROS topic name: tokens of [A-Za-z0-9_] not starting with a digit, separated by '/'"
            ));
        }
    }
    Ok(())
}

impl FalconConfig {
    /// Reads, parses and validates a config file.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read { path: path.into(), source })?;
        Self::parse(&text, path)
    }

    pub fn parse(text: &str, origin: &Path) -> Result<Self, ConfigError> {
        let config: FalconConfig =
            toml::from_str(text).map_err(|e| ConfigError::Parse { path: origin.into(), message: e.to_string() })?;
        config.validate()?;
        Ok(config)
    }

    pub fn to_toml(&self) -> String {
        toml::to_string_pretty(self).expect("config is always serialisable")
    }

    pub fn validate(&self) -> Result<(), ConfigError> {
        crate::keys::Keys::new(&self.robot).map_err(|e| invalid("robot", e.to_string()))?;
        let s = &self.safety;
        for (field, ms) in [
            ("safety.latent_timeout_ms", s.latent_timeout_ms),
            ("safety.camera_timeout_ms", s.camera_timeout_ms),
            ("safety.state_timeout_ms", s.state_timeout_ms),
            ("safety.operator_timeout_ms", s.operator_timeout_ms),
            ("safety.handback_hold_ms", s.handback_hold_ms),
        ] {
            if ms == 0 || ms > 60_000 {
                return Err(invalid(field, format!("{ms} outside 1..=60000")));
            }
        }
        let b = &self.limits.base;
        for (field, r) in [
            ("limits.base.vx", b.vx),
            ("limits.base.vy", b.vy),
            ("limits.base.wz", b.wz),
            ("limits.base.pitch", b.pitch),
            ("limits.base.height", b.height),
            ("limits.arm.gripper", self.limits.arm.gripper),
        ] {
            check_range(field, r)?;
        }
        if !(b.height[0]..=b.height[1]).contains(&b.nominal_height) {
            return Err(invalid("limits.base.nominal_height", "outside limits.base.height"));
        }
        let a = &self.limits.arm;
        for i in 0..3 {
            check_range("limits.arm.workspace_min/max", [a.workspace_min[i], a.workspace_max[i]])?;
        }
        for (field, v) in
            [("limits.arm.max_linear_speed", a.max_linear_speed), ("limits.arm.max_angular_speed", a.max_angular_speed)]
        {
            if !(v.is_finite() && v > 0.0) {
                return Err(invalid(field, "must be positive"));
            }
        }
        let r = &self.rates;
        for (field, hz) in [
            ("rates.policy_hz", r.policy_hz),
            ("rates.arm_driver_hz", r.arm_driver_hz),
            ("rates.base_cmd_hz", r.base_cmd_hz),
            ("rates.latent_hz", r.latent_hz),
        ] {
            if !(hz.is_finite() && hz > 0.0 && hz <= 10_000.0) {
                return Err(invalid(field, format!("{hz} outside (0, 10000]")));
            }
        }
        if r.latent_hz < 10.0 {
            return Err(invalid("rates.latent_hz", "the coordinator must publish z_t at 10 Hz or more"));
        }
        if self.coordinator.task.is_empty() {
            return Err(invalid("coordinator.task", "must name a task"));
        }
        self.cameras.validate()?;
        self.llc.validate()?;
        if self.sim.base == SimBase::Legged && self.llc.policy.is_none() {
            return Err(invalid("sim.base", "`legged` drives the simulated legs with `llc.policy`, which is not set"));
        }
        Ok(())
    }
}

fn check_range(field: &str, [min, max]: [f32; 2]) -> Result<(), ConfigError> {
    if !(min.is_finite() && max.is_finite() && min <= max) {
        return Err(invalid(field, format!("[{min}, {max}] is not an ordered finite range")));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unknown_field_is_refused_by_name() {
        let err = FalconConfig::parse("[safety]\nlatent_timeout_msec = 5\n", Path::new("x.toml")).unwrap_err();
        assert!(err.to_string().contains("latent_timeout_msec"), "{err}");
    }

    #[test]
    fn bad_value_names_the_dotted_field() {
        let err = FalconConfig::parse("[limits.base]\nvx = [1.0, -1.0]\n", Path::new("x.toml")).unwrap_err();
        assert!(err.to_string().contains("limits.base.vx"), "{err}");
        let err = FalconConfig::parse("[rates]\nlatent_hz = 2.0\n", Path::new("x.toml")).unwrap_err();
        assert!(err.to_string().contains("rates.latent_hz"), "{err}");
    }

    #[test]
    fn llc_rates_must_divide_and_its_gains_be_sane() {
        let llc = FalconConfig::default().llc;
        assert_eq!(llc.substeps(), 4, "paper: 50 Hz policy, 200 Hz joints");
        for (text, field) in [
            ("[llc]\njoint_hz = 210.0\n", "llc.joint_hz"),
            ("[llc]\npolicy_hz = 300.0\n", "llc.joint_hz"),
            ("[llc]\nkp = -1.0\n", "llc.kp"),
            ("[llc]\nfall_tilt_deg = 0.0\n", "llc.fall_tilt_deg"),
            ("[llc]\ncommand_timeout_ms = 0\n", "llc.command_timeout_ms"),
            ("[llc]\ndefault_joint_offsets = [0.0, 0.8]\n", "default_joint_offsets"),
        ] {
            let err = FalconConfig::parse(text, Path::new("x.toml")).unwrap_err();
            assert!(err.to_string().contains(field), "{text}: {err}");
        }
        let offsets =
            "[llc]\ndefault_joint_offsets = [0.0, 0.8, -1.5, 0.0, 0.8, -1.5, 0.0, 0.8, -1.5, 0.0, 0.8, -1.5]\n";
        let c = FalconConfig::parse(offsets, Path::new("x.toml")).unwrap();
        assert_eq!(c.llc.default_joint_offsets.unwrap()[2], -1.5);
    }

    #[test]
    fn cameras_default_to_native_keys_and_ros_sources_map_to_bridge_keys() {
        let keys = crate::keys::Keys::new("go2").unwrap();
        let c = FalconConfig::default();
        assert_eq!(c.cameras.get(Camera::Wrist).zenoh_key(&keys, Camera::Wrist), keys.camera(Camera::Wrist));
        let text = r#"
            [cameras.wrist]
            source = "ros2"
            key = "robot1/wrist/image_raw"
            [cameras.body]
            source = "ros2"
            topic = "/robot1/body/image_raw"
            [cameras.head]
            source = "ros2"
            topic = "/robot1/head/image_raw"
            bridge = "rmw_zenoh"
            domain_id = 7
        "#;
        let c = FalconConfig::parse(text, Path::new("x.toml")).unwrap();
        let key = |cam: Camera| c.cameras.get(cam).zenoh_key(&keys, cam);
        assert_eq!(key(Camera::Wrist), "robot1/wrist/image_raw");
        assert_eq!(key(Camera::Body), "robot1/body/image_raw");
        assert_eq!(key(Camera::Head), "7/robot1/head/image_raw/sensor_msgs::msg::dds_::Image_/*");
        let back = FalconConfig::parse(&c.to_toml(), Path::new("printed")).unwrap();
        assert_eq!(back, c);
    }

    #[test]
    fn bad_camera_sources_name_the_field() {
        for (text, field) in [
            ("[cameras.wrist]\nsource = \"ros2\"\n", "cameras.wrist.topic"),
            ("[cameras.body]\nkey = \"a/b\"\n", "cameras.body.key"),
            ("[cameras.head]\nsource = \"ros2\"\nkey = \"/a/b\"\n", "cameras.head.key"),
            ("[cameras.head]\nsource = \"ros2\"\nkey = \"a//b\"\n", "cameras.head.key"),
            ("[cameras.head]\nsource = \"ros2\"\nkey = \"a\"\ntopic = \"b\"\n", "cameras.head.key"),
            ("[cameras.wrist]\nsource = \"ros2\"\ntopic = \"/a/1b\"\n", "cameras.wrist.topic"),
            ("[cameras.wrist]\nsource = \"ros2\"\ntopic = \"/a//b\"\n", "cameras.wrist.topic"),
            ("[cameras.wrist]\nsource = \"ros2\"\ntopic = \"/a\"\ndomain_id = 1\n", "cameras.wrist.domain_id"),
        ] {
            let err = FalconConfig::parse(text, Path::new("x.toml")).unwrap_err().to_string();
            assert!(err.contains(field), "{text:?}: {err}");
        }
        let err = FalconConfig::parse("[cameras.wrist]\nsource = \"dds\"\n", Path::new("x.toml")).unwrap_err();
        assert!(err.to_string().contains("dds"), "{err}");
        let err = FalconConfig::parse("[cameras.tail]\nsource = \"ros2\"\n", Path::new("x.toml")).unwrap_err();
        assert!(err.to_string().contains("tail"), "{err}");
    }

    #[test]
    fn printed_config_parses_back_to_the_same_value() {
        let mut c = FalconConfig { robot: "go2".into(), ..FalconConfig::default() };
        c.zenoh.connect = vec!["tcp/10.0.0.2:7447".into()];
        let back = FalconConfig::parse(&c.to_toml(), Path::new("printed")).unwrap();
        assert_eq!(back, c);
    }
}
