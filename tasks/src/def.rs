//! The shape of a task file. Field meanings are in the shipped files (`tasks/t1.toml`, `tasks/t2.toml`).

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::error::TaskError;

/// One task: what the operator is told, the coordinator's language-defined phases, the stages the simulator
/// scores, where and how an episode starts, and its time limit.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Task {
    pub id: String,
    pub name: String,
    /// The task's language instruction (`p_text`, paper Eq. 2).
    pub instruction: String,
    /// Episode time limit, seconds.
    pub time_limit_s: f32,
    /// Names of the scored stages in task order (each a success predicate of the simulator).
    pub stages: Vec<String>,
    /// The stages whose success is task success; absent: every stage.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub success: Option<Vec<String>>,
    pub start: Start,
    /// The K language-defined phases (paper Sec. IV-D.2). K need not equal the number of stages.
    pub phases: Vec<Phase>,
    /// Start regions by name; `center` is the training distribution.
    pub regions: BTreeMap<String, Region>,
    /// Where this definition was read from (an embedded file's name or a path), for error messages.
    #[serde(skip)]
    pub origin: String,
}

/// The world's state at the start of an episode, drawn uniformly from `[min, max]` ranges.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Start {
    /// Top drawer opening, metres.
    pub drawer_opening: [f32; 2],
    /// Whether the episode starts with the toy in the gripper.
    pub holding_toy: bool,
    /// Toy position on the cabinet top (world x, y), metres; unused when `holding_toy`.
    pub toy_x: [f32; 2],
    pub toy_y: [f32; 2],
}

/// A language-defined phase: a name and the two prompts the phase and progress head compares views with.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Phase {
    pub name: String,
    /// Describes the phase under way, e.g. "the robot is closing the drawer".
    pub ongoing: String,
    /// Describes the phase completed, e.g. "the drawer is fully closed".
    pub done: String,
}

/// A start region: trunk position (world x, y, metres) and heading (degrees), each a `[min, max]` range.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Region {
    pub x: [f32; 2],
    pub y: [f32; 2],
    pub yaw_deg: [f32; 2],
}

impl Task {
    /// The stages whose success is task success (`success`, or every stage).
    pub fn success_stages(&self) -> &[String] {
        self.success.as_deref().unwrap_or(&self.stages)
    }

    pub fn region(&self, name: &str) -> Result<&Region, TaskError> {
        self.regions.get(name).ok_or_else(|| TaskError::NoRegion {
            task: self.id.clone(),
            region: name.to_string(),
            known: self.regions.keys().cloned().collect::<Vec<_>>().join(", "),
        })
    }
}
