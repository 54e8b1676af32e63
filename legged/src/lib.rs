//! Legged simulation for the learned locomotion controller (paper Sec. IV-C): the quadruped of the robot
//! description as a rapier3d multibody with ground contact, PD-driven joints at 200 Hz, and per-episode domain
//! randomisation of friction, payload, motor strength and latency.

mod convert;
pub mod model;
pub mod randomize;
pub mod sim;

pub use model::LeggedModel;
pub use randomize::{EpisodeParams, Randomization};
pub use sim::{LegState, LeggedSim, PdTargets, DT};
