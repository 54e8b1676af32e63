//! The controller's runtime: a policy step every `joint_hz / policy_hz` joint cycles (paper: 50 Hz policy,
//! 200 Hz joints), each new target reached by linear interpolation over those cycles, with the protections a
//! legged robot needs around a learned policy — action clipping, joint-limit clamps, a watchdog that stands the
//! robot still when `a_quad` goes stale, and fall detection that drops to damping mode until reset.

use falcon_common::config::LlcSection;
use falcon_common::msg::{BaseCommand, BaseState, CommandSource, LegJointCommand, LEG_JOINTS};
use serde::Serialize;

use crate::{observation, OBS_DIM};

/// What turns an observation into an action (the PPO actor; doubles in tests).
pub trait LocomotionPolicy: Send {
    fn name(&self) -> String;
    /// Whether the observation ends with the previous action (then `OBS_DIM + 12` values).
    fn uses_last_action(&self) -> bool;
    fn act(&mut self, obs: &[f32]) -> anyhow::Result<[f32; LEG_JOINTS]>;
}

impl LocomotionPolicy for crate::actor::Actor {
    fn name(&self) -> String {
        format!("mlp {:?}", self.spec().hidden)
    }

    fn uses_last_action(&self) -> bool {
        self.spec().last_action
    }

    fn act(&mut self, obs: &[f32]) -> anyhow::Result<[f32; LEG_JOINTS]> {
        crate::actor::Actor::act(self, obs)
    }
}

/// What the controller is doing.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
#[serde(rename_all = "snake_case", tag = "mode")]
pub enum Mode {
    /// Tracking `a_quad` with the policy.
    Walking,
    /// The body tipped past `fall_tilt_deg`: zero stiffness, damping only, until [`LlcController::reset`].
    Damping { tilt_deg: f32 },
}

/// Counters for `falcon status` and the benchmarks.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct LlcCounters {
    pub joint_cycles: u64,
    pub policy_steps: u64,
    /// Policy steps that ran on the standing command because `a_quad` was missing or stale.
    pub stale_command_steps: u64,
    /// Policy actions with at least one component past `action_clip`.
    pub clipped_actions: u64,
    /// Joint targets moved inside the joint limits.
    pub clamped_targets: u64,
    pub falls: u64,
    pub policy_errors: u64,
}

pub struct LlcController {
    config: LlcSection,
    offsets: [f32; LEG_JOINTS],
    limits: [[f32; 2]; LEG_JOINTS],
    nominal_height: f32,
    policy: Box<dyn LocomotionPolicy>,
    command: Option<(BaseCommand, u64)>,
    last_action: [f32; LEG_JOINTS],
    /// Interpolation from `from` to `to` over the policy step's joint cycles; `cycle` of them done.
    from: [f32; LEG_JOINTS],
    to: [f32; LEG_JOINTS],
    cycle: usize,
    started: bool,
    mode: Mode,
    seq: u64,
    counters: LlcCounters,
}

impl LlcController {
    /// `offsets`: the joint positions a zero action holds; `limits`: `[lower, upper]` per joint;
    /// `nominal_height`: the standing command's height (the watchdog's fallback).
    pub fn new(
        config: LlcSection,
        offsets: [f32; LEG_JOINTS],
        limits: [[f32; 2]; LEG_JOINTS],
        nominal_height: f32,
        policy: Box<dyn LocomotionPolicy>,
    ) -> Self {
        Self {
            config,
            offsets,
            limits,
            nominal_height,
            policy,
            command: None,
            last_action: [0.0; LEG_JOINTS],
            from: offsets,
            to: offsets,
            cycle: 0,
            started: false,
            mode: Mode::Walking,
            seq: 0,
            counters: LlcCounters::default(),
        }
    }

    pub fn policy_name(&self) -> String {
        self.policy.name()
    }

    pub fn mode(&self) -> Mode {
        self.mode
    }

    pub fn counters(&self) -> LlcCounters {
        self.counters
    }

    /// The newest `a_quad`, received at `now_ns`.
    pub fn set_command(&mut self, command: BaseCommand, now_ns: u64) {
        self.command = Some((command, now_ns));
    }

    /// Leaves damping mode and restarts from the measured pose on the next cycle (after the robot was stood
    /// up again).
    pub fn reset(&mut self) {
        self.mode = Mode::Walking;
        self.started = false;
        self.cycle = 0;
        self.last_action = [0.0; LEG_JOINTS];
    }

    /// The command a policy step reads: the newest `a_quad` while fresh, else standing still.
    fn effective_command(&mut self, now_ns: u64) -> BaseCommand {
        let timeout_ns = self.config.command_timeout_ms * 1_000_000;
        match self.command {
            Some((c, at)) if now_ns.saturating_sub(at) <= timeout_ns => c,
            _ => {
                self.counters.stale_command_steps += 1;
                BaseCommand {
                    seq: 0,
                    stamp_ns: now_ns,
                    source: CommandSource::SafetyHold,
                    vx: 0.0,
                    vy: 0.0,
                    wz: 0.0,
                    pitch: 0.0,
                    height: self.nominal_height,
                }
            }
        }
    }

    /// One joint cycle (call at `joint_hz`) with the newest measured state: the leg command to send.
    pub fn tick(&mut self, state: &BaseState, now_ns: u64) -> LegJointCommand {
        self.counters.joint_cycles += 1;
        self.seq += 1;
        if let Mode::Walking = self.mode {
            let tilt_deg = tilt_deg(&state.projected_gravity);
            if tilt_deg > self.config.fall_tilt_deg {
                self.counters.falls += 1;
                self.mode = Mode::Damping { tilt_deg };
                tracing::warn!(tilt_deg, "the body fell: leg controller in damping mode until reset");
            }
        }
        if let Mode::Damping { .. } = self.mode {
            return LegJointCommand {
                seq: self.seq,
                stamp_ns: now_ns,
                positions: state.joint_positions,
                kp: 0.0,
                kd: self.config.damping_kd,
            };
        }
        if !self.started {
            // Start from where the legs are, not from a jump to the standing pose.
            self.from = state.joint_positions;
            self.to = state.joint_positions;
            self.cycle = self.config.substeps();
            self.started = true;
        }
        let substeps = self.config.substeps().max(1);
        if self.cycle >= substeps {
            self.policy_step(state, now_ns);
        }
        self.cycle += 1;
        let f = self.cycle as f32 / substeps as f32;
        let positions = std::array::from_fn(|i| self.from[i] + (self.to[i] - self.from[i]) * f);
        LegJointCommand { seq: self.seq, stamp_ns: now_ns, positions, kp: self.config.kp, kd: self.config.kd }
    }

    fn policy_step(&mut self, state: &BaseState, now_ns: u64) {
        self.counters.policy_steps += 1;
        let command = self.effective_command(now_ns);
        let s = observation(state, &command);
        let mut obs: Vec<f32> = Vec::with_capacity(OBS_DIM + LEG_JOINTS);
        obs.extend_from_slice(&s);
        if self.policy.uses_last_action() {
            obs.extend_from_slice(&self.last_action);
        }
        let clip = self.config.action_clip;
        let action = match self.policy.act(&obs) {
            Ok(a) if a.iter().all(|v| v.is_finite()) => a,
            result => {
                // A policy that fails or emits NaN holds the last target: never send garbage to motors.
                self.counters.policy_errors += 1;
                let why = result.err().map(|e| e.to_string()).unwrap_or_else(|| "non-finite action".into());
                tracing::warn!(%why, "leg policy step failed; holding the last target");
                self.from = self.to;
                self.cycle = 0;
                return;
            }
        };
        if action.iter().any(|v| v.abs() > clip) {
            self.counters.clipped_actions += 1;
        }
        let action = action.map(|v| v.clamp(-clip, clip));
        self.last_action = action;
        let mut clamped = false;
        let target: [f32; LEG_JOINTS] = std::array::from_fn(|i| {
            let q = self.offsets[i] + self.config.action_scale * action[i];
            let [lo, hi] = self.limits[i];
            let c = q.clamp(lo, hi);
            clamped |= c != q;
            c
        });
        if clamped {
            self.counters.clamped_targets += 1;
        }
        // Interpolate from where the previous step's interpolation ended (its target).
        self.from = self.to;
        self.to = target;
        self.cycle = 0;
    }
}

/// Angle between the body's down axis and gravity, degrees (0 upright, 90 on its side).
pub fn tilt_deg(projected_gravity: &[f32; 3]) -> f32 {
    let n = projected_gravity.iter().map(|g| g * g).sum::<f32>().sqrt();
    if n < 1e-6 {
        return 0.0;
    }
    (-projected_gravity[2] / n).clamp(-1.0, 1.0).acos().to_degrees()
}
