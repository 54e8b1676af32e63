//! The arm agent: its own cameras (wrist, body), its own state and `z_t` in; end-effector set-points (and,
//! with a kinematics model, joint targets) out. It reads nothing the base agent writes.

pub mod agent;
pub mod cli;
pub mod diffusion;
#[cfg(feature = "test-doubles")]
pub mod doubles;
pub mod driver;
pub mod joint_driver;
pub mod kinematics;
pub mod observation;
pub mod teleop;

pub use observation::{ArmAction, ArmObservation};
