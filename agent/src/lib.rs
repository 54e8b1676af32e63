//! The agent runtime: everything the arm agent and the base agent share. A side is defined by [`Side`] (its
//! cameras, state, actions, driver and teleop mapping); this crate runs it — perception and stop reasons, the
//! policy runner with its action queue, teleop sessions and input devices, the Zenoh loop and the command line.
//! In-process evaluation ticks the same [`SideControl`], so a score measures what deploys. The coordinator
//! does not link this crate.

pub mod act;
pub mod centralized;
pub mod centralized_cli;
pub mod centralized_diffusion;
pub mod chunk;
pub mod cli;
pub mod control;
pub mod diffusion;
pub mod inputs;
pub mod observation;
/// The loop pacer moved to `falcon_common::pace` (the coordinator paces its loop the same way).
pub use falcon_common::pace;
pub mod perception;
pub mod policy;
pub mod run;
pub mod runner;
pub mod side;
pub mod takeover;
pub mod teleop;

pub use control::{Control, SideControl, TickOutcome};
pub use observation::Observation;
pub use perception::{Driving, Perception, Received};
pub use policy::{Policy, TickObserver};
pub use runner::{Inference, PolicyRunner, PolicyStep, PolicyTicker};
pub use side::{Side, SideDriver, TeleopMapping};
