//! Evaluation on the embedded simulator: the agents' policies drive the robot in-process through the deployed
//! agent runtime (policy runner, action queue, safety monitor, side drivers) on the simulator's clock
//! (simulated time waits for inference), and episodes are scored stage by stage. The paper-reproduction experiments build on [`run_episode`] and [`StageTable`].

pub mod episode;
pub mod experiment;
pub mod operator;
pub mod parallel;
pub mod phase_plot;
mod plot_style;
pub mod table;

pub use episode::{
    run_episode, run_episode_from, CommandDigests, EpisodeRun, HandoverSample, NumberedCommand, OperatedTicks,
    PhaseSample, SideBy, StreamDigest, TrajectorySample,
};
pub use operator::{SimulatedOperator, TakeoverPlan};
pub use table::StageTable;
