//! Evaluation on the embedded simulator: the agents' policies drive the robot in-process (lockstep: simulated
//! time waits for inference), through the same drivers as on the robot, and episodes are scored stage by
//! stage. The paper-reproduction experiments build on [`run_episode`] and [`StageTable`].

pub mod episode;
pub mod table;

pub use episode::{run_episode, SideControl};
pub use table::StageTable;
