//! The simulator: FALCON's embedded default robot and the paper's two tasks.

pub mod base;
pub mod bench;
pub mod bridge;
pub mod caption;
pub mod cli;
pub mod clip_data;
pub mod collect;
pub mod episode;
pub mod experts;
pub mod geom;
pub mod legged_base;
pub mod phase_truth;
pub mod picture;
pub mod render;
pub mod scene;
pub mod sim;
pub mod stages;
pub mod task;
pub mod world;
