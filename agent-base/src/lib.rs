//! The base agent: its own cameras (head, body), its own state and `z_t` in; `a_quad` out to the LLC.
//! It reads nothing the arm agent writes.

pub mod agent;
pub mod cli;
pub mod diffusion;
#[cfg(feature = "test-doubles")]
pub mod doubles;
pub mod driver;
pub mod observation;
pub mod teleop;

pub use observation::{BaseAction, BaseObservation};
