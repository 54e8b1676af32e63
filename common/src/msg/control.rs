use serde::{Deserialize, Serialize};

use super::ControlHolder;
use crate::codec::{check_text, ValidationError};

/// Emergency stop: `engaged = true` stops every driver at once; `false` releases it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EStop {
    pub stamp_ns: u64,
    pub engaged: bool,
    pub source: String,
    pub reason: String,
}

impl EStop {
    pub fn validate(&self) -> Result<(), ValidationError> {
        check_text("source", &self.source)?;
        check_text("reason", &self.reason)
    }
}

/// Outcome of one task stage, as judged by its success predicate.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StageResult {
    pub stage: String,
    pub success: bool,
    /// Simulated or wall seconds from episode start when the stage finished (or failed).
    pub at_s: f32,
}

/// Episode control between the evaluator/simulator and every program.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum EpisodeControl {
    Reset {
        episode_id: u64,
        task_id: String,
        seed: u64,
        region: String,
    },
    Start {
        episode_id: u64,
    },
    Stop {
        episode_id: u64,
        reason: String,
    },
    Result {
        episode_id: u64,
        success: bool,
        reason: String,
        stages: Vec<StageResult>,
        duration_s: f32,
    },
    /// A side changed hands between its policy and an operator (added after the others, so recordings made
    /// before it still decode).
    Handover {
        side: String,
        to: ControlHolder,
        reason: String,
        stamp_ns: u64,
    },
}

impl EpisodeControl {
    pub fn validate(&self) -> Result<(), ValidationError> {
        match self {
            EpisodeControl::Reset { task_id, region, .. } => {
                check_text("task_id", task_id)?;
                check_text("region", region)
            }
            EpisodeControl::Start { .. } => Ok(()),
            EpisodeControl::Handover { side, reason, .. } => {
                check_text("side", side)?;
                check_text("reason", reason)
            }
            EpisodeControl::Stop { reason, .. } => check_text("reason", reason),
            EpisodeControl::Result { reason, stages, duration_s, .. } => {
                check_text("reason", reason)?;
                if stages.len() > 32 {
                    return Err(ValidationError::new("stages", "more than 32 stages"));
                }
                for s in stages {
                    check_text("stages.stage", &s.stage)?;
                }
                if !duration_s.is_finite() || *duration_s < 0.0 {
                    return Err(ValidationError::new("duration_s", "must be finite and non-negative"));
                }
                Ok(())
            }
        }
    }
}

/// Simulated time, published on `clock` in lockstep mode (like ROS `/clock`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct ClockTick {
    pub sim_time_ns: u64,
    pub step: u64,
}
