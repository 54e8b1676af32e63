//! The base driver: the one path every `a_quad` takes to the LLC, from the policy or from teleop.
//! Clamps to limits, and in safe-stop commands zero velocity while holding pitch and height.

use falcon_common::config::BaseLimits;
use falcon_common::limits::clamp_base;
use falcon_common::msg::{BaseCommand, BaseState, CommandSource};
use falcon_common::safety::SafetyState;

use falcon_agent::SideDriver;

use crate::side::BaseSide;
use crate::BaseAction;

pub struct BaseDriver {
    limits: BaseLimits,
    goal: Option<(BaseAction, CommandSource)>,
    /// Pitch and height held in safe-stop: the last commanded ones, else the measured ones, else nominal.
    hold: (f32, f32),
    /// Whether the next measured state should seed `hold` (at start and after an episode reset).
    seed_hold: bool,
    seq: u64,
    pub clamped: u64,
    pub rejected: u64,
}

impl BaseDriver {
    pub fn new(limits: BaseLimits) -> Self {
        let hold = (0.0, limits.nominal_height);
        Self { limits, goal: None, hold, seed_hold: true, seq: 0, clamped: 0, rejected: 0 }
    }

    /// Sets what the side wants; non-finite actions are rejected and the previous goal kept.
    pub fn set_goal(&mut self, action: BaseAction, source: CommandSource) {
        if action.iter().all(|v| v.is_finite()) {
            self.goal = Some((action, source));
        } else {
            self.rejected += 1;
            tracing::warn!("rejected non-finite base action {action:?}");
        }
    }

    pub fn has_goal(&self) -> bool {
        self.goal.is_some()
    }

    pub fn clear_goal(&mut self) {
        self.goal = None;
    }

    /// Seeds the held pitch/height from the first measurement (of the run or of an episode) before anything
    /// was commanded.
    pub fn observe(&mut self, state: &BaseState) {
        if self.seed_hold && self.goal.is_none() {
            self.hold = (state.pitch, state.height);
            self.seed_hold = false;
        }
    }

    /// Forgets the goal and the held pose: the next measured state seeds the hold again.
    pub fn reset(&mut self) {
        self.goal = None;
        self.seed_hold = true;
    }

    /// The command to send this tick.
    pub fn command(&mut self, safety: SafetyState, stamp_ns: u64) -> BaseCommand {
        self.seq += 1;
        let (pitch, height) = self.hold;
        let hold = BaseCommand {
            seq: self.seq,
            stamp_ns,
            source: CommandSource::SafetyHold,
            vx: 0.0,
            vy: 0.0,
            wz: 0.0,
            pitch,
            height,
        };
        let cmd = match (safety, self.goal) {
            (SafetyState::Running, Some(([vx, vy, wz, pitch, height], source))) => {
                BaseCommand { source, vx, vy, wz, pitch, height, ..hold }
            }
            _ => hold,
        };
        let (cmd, clamped) = clamp_base(&cmd, &self.limits);
        if clamped {
            self.clamped += 1;
        }
        if cmd.source != CommandSource::SafetyHold {
            self.hold = (cmd.pitch, cmd.height);
        }
        cmd
    }
}

impl SideDriver<BaseSide> for BaseDriver {
    fn observe(&mut self, state: &BaseState) {
        BaseDriver::observe(self, state);
    }

    /// The base's teleop mapping is set-point style and needs no seed.
    fn current(&self) -> Option<BaseAction> {
        None
    }

    fn set_goal(&mut self, action: BaseAction, source: CommandSource) {
        BaseDriver::set_goal(self, action, source);
    }

    fn clear_goal(&mut self) {
        BaseDriver::clear_goal(self);
    }

    fn has_goal(&self) -> bool {
        BaseDriver::has_goal(self)
    }

    fn reset(&mut self) {
        BaseDriver::reset(self);
    }

    fn step(&mut self, safety: SafetyState, _dt: f32, now_ns: u64) -> Option<BaseCommand> {
        Some(self.command(safety, now_ns))
    }

    fn status(&self) -> serde_json::Value {
        serde_json::json!({ "clamped": self.clamped, "rejected": self.rejected })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn safe_stop_zeroes_velocity_and_holds_the_last_pose() {
        let mut d = BaseDriver::new(BaseLimits::default());
        d.set_goal([0.4, 0.1, 0.2, 0.1, 0.25], CommandSource::Policy);
        let run = d.command(SafetyState::Running, 1);
        assert_eq!(run.as_array(), [0.4, 0.1, 0.2, 0.1, 0.25]);
        let hold = d.command(SafetyState::SafeStop, 2);
        assert_eq!(hold.source, CommandSource::SafetyHold);
        assert_eq!(hold.as_array(), [0.0, 0.0, 0.0, 0.1, 0.25]);
        assert!(d.command(SafetyState::Running, 3).vx > 0.0, "resumes");
    }

    fn state(pitch: f32, height: f32) -> BaseState {
        BaseState {
            seq: 0,
            stamp_ns: 0,
            velocity: [0.0; 3],
            pitch,
            height,
            projected_gravity: [0.0, 0.0, -1.0],
            angular_velocity: [0.0; 3],
            joint_positions: [0.0; 12],
            joint_velocities: [0.0; 12],
        }
    }

    #[test]
    fn a_reset_drops_the_goal_and_holds_the_next_measured_pose() {
        let mut d = BaseDriver::new(BaseLimits::default());
        d.observe(&state(0.0, 0.30));
        d.set_goal([0.4, 0.0, 0.0, 0.1, 0.25], CommandSource::Policy);
        d.command(SafetyState::Running, 1);
        d.reset();
        assert!(!d.has_goal());
        d.observe(&state(-0.05, 0.28));
        let hold = d.command(SafetyState::SafeStop, 2);
        assert_eq!(hold.as_array(), [0.0, 0.0, 0.0, -0.05, 0.28], "the new episode's pose, not the old goal's");
        d.observe(&state(0.2, 0.35));
        assert_eq!(d.command(SafetyState::SafeStop, 3).as_array(), [0.0, 0.0, 0.0, -0.05, 0.28], "seeded once");
    }

    #[test]
    fn out_of_range_goal_is_clamped_and_nan_rejected() {
        let l = BaseLimits::default();
        let mut d = BaseDriver::new(l.clone());
        d.set_goal([9.0, 0.0, 0.0, 0.0, 1.0], CommandSource::Teleop);
        let c = d.command(SafetyState::Running, 1);
        assert_eq!((c.vx, c.height), (l.vx[1], l.height[1]));
        assert_eq!(d.clamped, 1);
        d.set_goal([f32::NAN, 0.0, 0.0, 0.0, 0.3], CommandSource::Policy);
        assert_eq!(d.rejected, 1);
        assert_eq!(d.command(SafetyState::Running, 2).vx, l.vx[1], "previous goal kept");
    }
}
