//! Helpers for the multi-process tests: finding the built binaries, free localhost ports, an in-test Zenoh
//! router, child processes that are killed when dropped, and observers that watch what the drivers send.

pub mod doubles;
pub mod faults_support;
pub mod harness;
pub mod netns;
pub mod relay;
pub mod rig;
