//! FALCON's tasks as data. A task file (`tasks/t1.toml`, `tasks/t2.toml`, or any TOML file with the same
//! fields) holds the language instruction, the language-defined phases with their ongoing and done prompts
//! (what the coordinator encodes), the names of the stages the simulator scores, the start regions and the
//! start and time limits. Readers (coordinator, simulator, evaluation) share it without depending on each other.
//!
//! Phases are not stages: the K phases scaffold the coordinator's phase and progress head, the stages are
//! success predicates of the simulator. Their counts may differ (Task 2: four phases, three stages).

mod def;
mod error;
mod load;
mod validate;

pub use def::{Phase, Region, Start, Task};
pub use error::TaskError;
pub use load::EMBEDDED;

#[cfg(test)]
mod tests;
