//! A human operator beside a running policy: what `falcon teleop` sends a side (`teleop/{side}`), and what each
//! side reports about who drives it (`status/{side}`), which the operator's terminal view shows.

use serde::{Deserialize, Serialize};

use super::CommandSource;
use crate::codec::{check_finite, check_text, ValidationError};

/// The most events one [`OperatorInput`] carries (a loop tick's worth of key repeats is far fewer).
pub const MAX_OPERATOR_EVENTS: usize = 64;

/// A gamepad stick or d-pad axis.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Axis {
    LeftX,
    LeftY,
    RightX,
    RightY,
    DPadX,
    DPadY,
}

/// One operator event for a side's teleop mapping (estop and quit stay with the operator's program).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum OperatorEvent {
    /// A key press (lower-case letter, or ' ' for space).
    Key(char),
    /// A stick axis, value in [-1, 1].
    Axis(Axis, f32),
    /// A named channel set to an absolute value (scripts), e.g. `vx = 0.3`.
    Set(String, f32),
}

/// The operator's stream to one side, sent at the operator's loop rate whether or not anything changed: a
/// heartbeat, so the side hands back to its policy when it stops (as when the operator's liveliness token goes).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OperatorInput {
    /// Differs between two runs of an operator program, so a restarted operator's messages (numbered from 1
    /// again) are not mistaken for repeats of the last one's.
    pub session: u64,
    pub seq: u64,
    pub stamp_ns: u64,
    /// The operator has taken the side over (true) or only watches it (false).
    pub engaged: bool,
    /// Events since the last message, in order.
    pub events: Vec<OperatorEvent>,
}

impl OperatorInput {
    pub fn validate(&self) -> Result<(), ValidationError> {
        if self.events.len() > MAX_OPERATOR_EVENTS {
            return Err(ValidationError::new("events", format!("more than {MAX_OPERATOR_EVENTS}")));
        }
        for event in &self.events {
            match event {
                OperatorEvent::Key(c) if c.is_control() => {
                    return Err(ValidationError::new("events.key", "a control character"))
                }
                OperatorEvent::Key(_) => {}
                OperatorEvent::Axis(_, v) => {
                    check_finite("events.axis", &[*v])?;
                    if v.abs() > 1.0 {
                        return Err(ValidationError::new("events.axis", format!("{v} is outside [-1, 1]")));
                    }
                }
                OperatorEvent::Set(name, v) => {
                    check_text("events.set", name)?;
                    check_finite("events.set", &[*v])?;
                }
            }
        }
        Ok(())
    }
}

/// Who drives a side now.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum ControlHolder {
    /// Its policy.
    Policy,
    /// An operator who took it over from the policy.
    Operator,
    /// The operator let go (or was lost): the side holds its pose before the policy drives again.
    HandingBack,
    /// An operator, with no policy behind (the agent runs `--control teleop`).
    Teleop,
}

impl ControlHolder {
    pub fn name(self) -> &'static str {
        match self {
            ControlHolder::Policy => "policy",
            ControlHolder::Operator => "operator",
            ControlHolder::HandingBack => "handing back",
            ControlHolder::Teleop => "operator (no policy)",
        }
    }
}

/// The most stop reasons a [`SideStatus`] lists.
pub const MAX_STATUS_REASONS: usize = 16;

/// What a side reports a few times a second on `status/{side}`: who drives it, its safety state, its last
/// command and what it knows of `z_t`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SideStatus {
    pub seq: u64,
    pub stamp_ns: u64,
    pub control: ControlHolder,
    /// Safe-stop (true) or running.
    pub holding: bool,
    /// Why it holds, in words.
    pub reasons: Vec<String>,
    /// The last command the driver sent and who produced it: `a_quad` for the base; x, y, z, qx, qy, qz, qw and
    /// the gripper opening for the arm (arm base frame).
    pub command: Vec<f32>,
    pub command_source: Option<CommandSource>,
    /// Age of the newest `z_t` (None: none received).
    pub latent_age_ms: Option<f32>,
    /// The coordinator's most likely phase, its belief and the task progress, from the newest `z_t`.
    pub phase: Option<(u8, f32)>,
    pub progress: Option<f32>,
    /// Control switches between policy and operator since the program started.
    pub switches: u64,
    /// Whether the side's operator program holds its liveliness token.
    pub operator_alive: bool,
}

impl SideStatus {
    pub fn validate(&self) -> Result<(), ValidationError> {
        if self.reasons.len() > MAX_STATUS_REASONS {
            return Err(ValidationError::new("reasons", format!("more than {MAX_STATUS_REASONS}")));
        }
        for r in &self.reasons {
            check_text("reasons", r)?;
        }
        if self.command.len() > 8 {
            return Err(ValidationError::new("command", "more than 8 values"));
        }
        check_finite("command", &self.command)?;
        check_finite("latent_age_ms", &[self.latent_age_ms.unwrap_or(0.0)])?;
        if let Some((_, belief)) = self.phase {
            check_finite("phase", &[belief])?;
        }
        check_finite("progress", &[self.progress.unwrap_or(0.0)])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn operator_input_refuses_out_of_range_events_by_field() {
        let mut input =
            OperatorInput { session: 7, seq: 1, stamp_ns: 0, engaged: true, events: vec![OperatorEvent::Key('w')] };
        assert!(input.validate().is_ok());
        input.events.push(OperatorEvent::Axis(Axis::LeftX, 1.5));
        assert_eq!(input.validate().unwrap_err().field, "events.axis");
        input.events[1] = OperatorEvent::Set("vx".into(), f32::NAN);
        assert_eq!(input.validate().unwrap_err().field, "events.set");
        input.events = vec![OperatorEvent::Key('a'); MAX_OPERATOR_EVENTS + 1];
        assert_eq!(input.validate().unwrap_err().field, "events");
    }
}
