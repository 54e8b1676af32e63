//! The arm agent: its own cameras (wrist, body), its own state and `z_t` in; end-effector set-points and their
//! IK joint targets out. It reads nothing the base agent writes. What is arm-specific lives here — the side
//! definition, its driver and its teleop mapping; the loop, safety, policy runner and command line are the
//! agent runtime's (`falcon-agent`).

pub mod driver;
pub mod side;
pub mod teleop;

pub use falcon_robot::ArmAction;
pub use side::ArmSide;

/// One policy-tick observation of the arm side (paper: wrist + body images, end-effector pose, `z_t`).
pub type ArmObservation = falcon_agent::Observation<falcon_common::msg::ArmState>;
