//! What makes an agent an arm agent or a base agent: its side definition. Everything else — the loop, the
//! safety rules, the policy runner, teleop sessions, the command line — is this crate's and the same for both.

use std::path::PathBuf;

use falcon_common::config::FalconConfig;
use falcon_common::msg::{Camera, CommandSource};
use falcon_common::safety::SafetyState;
use falcon_common::transport::Node;
use falcon_common::{Keys, Role, WireMessage};

use crate::teleop::TeleopEvent;

/// One side of the robot (arm or base): its cameras, state, actions, driver and teleop mapping.
pub trait Side: Sized + 'static {
    /// The side's own state message (`ArmState`, `BaseState`).
    type State: WireMessage + Clone + Send + 'static;
    /// What the policy or the operator asks of the driver.
    type Action: Clone + Send + std::fmt::Debug + 'static;
    /// What the driver sends towards the robot on one driver tick.
    type Command: Clone + std::fmt::Debug;
    type Driver: SideDriver<Self>;
    type Teleop: TeleopMapping<Self>;
    /// Publishers of the side's commands.
    type Outputs;

    /// "arm" or "base".
    const NAME: &'static str;
    /// The program's name, e.g. `falcon-agent-arm`.
    const PROGRAM: &'static str;
    /// One line for `--help`.
    const ABOUT: &'static str;
    /// The side's own cameras (paper Sec. IV-B), in the order its policy takes them.
    const CAMERAS: [Camera; 2];
    /// Identities under policy control and under teleop (the router's access control knows both).
    const POLICY_ROLE: Role;
    const TELEOP_ROLE: Role;

    fn state_key(keys: &Keys) -> String;
    /// The driver loop's rate.
    fn driver_hz(config: &FalconConfig) -> f64;
    /// The policy checkpoint the config names for this side.
    fn configured_policy(config: &FalconConfig) -> Option<PathBuf>;
    fn driver(config: &FalconConfig) -> anyhow::Result<Self::Driver>;
    fn teleop(config: &FalconConfig) -> Self::Teleop;
    /// The side's publishers (and, for the base with a leg controller configured, its leg-controller thread).
    fn outputs(node: &Node, config: &FalconConfig) -> anyhow::Result<Self::Outputs>;
    /// Where this side's operator sends [`falcon_common::msg::OperatorInput`], and where the side reports its
    /// [`falcon_common::msg::SideStatus`].
    fn operator_key(keys: &Keys) -> String;
    fn status_key(keys: &Keys) -> String;
    /// The side's own episode key, where it says when it changed hands.
    fn episode_key(keys: &Keys) -> String;
    /// A command's values and source, for the side's status (`a_quad`; or the arm's pose and gripper).
    fn command_values(command: &Self::Command) -> (Vec<f32>, CommandSource);
    /// Names and configured [min, max] of [`command_values`](Self::command_values), for the operator's view.
    fn command_limits(config: &FalconConfig) -> Vec<(String, Option<[f32; 2]>)>;
    /// The operator's key map on this side, one line per group of keys.
    const KEY_MAP: &'static [&'static str];
    fn publish(outputs: &Self::Outputs, command: &Self::Command) -> anyhow::Result<()>;

    /// The diffusion policy's side and its vectors: proprioception from the state, an action from an output row.
    const POLICY_SIDE: falcon_policy::Side;
    fn proprio(state: &Self::State) -> Vec<f32>;
    fn action_from_row(row: &[f32]) -> Self::Action;
}

/// The one path every action of a side takes to its robot: validation, clamps, interpolation, holds.
pub trait SideDriver<S: Side>: Send {
    /// A measured state (seeds set-points and holds before anything was commanded).
    fn observe(&mut self, state: &S::State);
    /// Where the driver is now, for seeding a teleop mapping.
    fn current(&self) -> Option<S::Action>;
    /// Sets the goal; invalid actions are rejected (the previous goal kept) and counted.
    fn set_goal(&mut self, action: S::Action, source: CommandSource);
    fn clear_goal(&mut self);
    fn has_goal(&self) -> bool;
    /// Forgets where the robot was and what it was asked (an episode reset put it somewhere new): no command
    /// until the next measured state seeds the driver again. Counters are kept.
    fn reset(&mut self);
    /// One driver tick: the command to send (None before the driver knows where the robot is).
    fn step(&mut self, safety: SafetyState, dt: f32, now_ns: u64) -> Option<S::Command>;
    /// Counters for `falcon status` (clamped, rejected, IK failures, ...).
    fn status(&self) -> serde_json::Value;
}

/// Operator events to the side's goals.
pub trait TeleopMapping<S: Side>: Send {
    /// The driver's current position, offered every tick; a mapping that jogs relative to it starts there.
    fn seed(&mut self, current: S::Action);
    /// Applies one event; false for one this side has no meaning for.
    fn apply(&mut self, event: &TeleopEvent) -> bool;
    /// The goal after `dt` seconds of continuous input; None until the mapping knows where to start.
    fn goal(&mut self, dt: f32) -> Option<S::Action>;
}
