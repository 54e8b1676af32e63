//! The coordinator's model, apart from its publishing loop: config, the trainable adapter, the fixed
//! language-defined phase/progress head, the contrastive projection heads and loss (training only) and the
//! checkpoint. Training code lives in `falcon-train`.

pub mod adapter;
pub mod checkpoint;
pub mod config;
pub mod contrastive;
pub mod frozen_clip;
pub mod phase_head;

pub use adapter::Adapter;
pub use checkpoint::{CoordinatorCheckpoint, CoordinatorMeta};
pub use config::CoordinatorConfig;
pub use phase_head::PhaseHead;
