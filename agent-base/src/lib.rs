//! The base agent: its own cameras (head, body), its own state and `z_t` in; `a_quad` out to the low-level
//! locomotion controller. It reads nothing the arm agent writes. What is base-specific lives here — the side
//! definition, its driver and its teleop mapping; the loop, safety, policy runner and command line are the
//! agent runtime's (`falcon-agent`).

pub mod driver;
pub mod side;
pub mod teleop;

pub use side::BaseSide;

/// `a_quad = [vx, vy, wz, pitch, height]`.
pub type BaseAction = [f32; 5];

/// One policy-tick observation of the base side (paper: head + body images, base proprio, `z_t`).
pub type BaseObservation = falcon_agent::Observation<falcon_common::msg::BaseState>;
