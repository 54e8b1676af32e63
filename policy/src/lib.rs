//! The diffusion policy shared by the arm agent, the base agent and the baselines.

pub mod dataset;
pub mod model;
