//! The coordinator: every camera, both proprioceptive states and the task instruction in; the shared latent
//! `z_t = [h_t, rho_t, p_t]` out, at 10 Hz or more. It is the only program both agents listen to.

pub mod cli;
pub mod clip_encoder;
pub mod coordinator;
pub mod encoder;
pub mod model;

pub use encoder::{CoordinatorObservation, LatentEncoder, LatentParts};
