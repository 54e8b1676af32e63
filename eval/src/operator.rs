//! Simulated operators in the evaluation loop, for the human-in-the-loop experiments (paper Sec. V-E): a
//! scripted expert's command seen through an operator profile (reaction latency, tremor, hesitation) drives
//! one side through that side's teleop interface — the channel events `falcon teleop --input script:` sends —
//! either for the whole episode in place of the side's program (`--control teleop`), or by taking a running
//! policy's side over and handing it back through the side's [`falcon_agent::takeover::Arbiter`], exactly as a
//! person at `falcon teleop` does. The operator reads the world (it stands for a person who sees the scene);
//! what reaches the side is only what a person's device would send.

use falcon_agent::teleop::TeleopEvent;
use falcon_agent::Side;
use falcon_agent_arm::ArmSide;
use falcon_agent_base::BaseSide;
use falcon_common::msg::OperatorInput;
use falcon_sim::episode::{target_channels, POLICY_EVERY};
use falcon_sim::experts::{ArmExpert, BaseExpert, Operator, OperatorProfile};
use falcon_sim::sim::{SimWorld, DT};

/// World steps between two messages of a simulated operator: 50 Hz, the loop rate of `falcon teleop`.
pub const OPERATOR_EVERY: u64 = 2;

/// When a simulated operator holds a policy-driven side: engaged inside any of the windows (simulated seconds
/// from the episode's start, start inclusive, end exclusive), watching outside them.
#[derive(Debug, Clone, PartialEq)]
pub struct TakeoverPlan {
    pub profile: OperatorProfile,
    pub profile_name: String,
    pub windows: Vec<[f32; 2]>,
}

impl TakeoverPlan {
    /// `PROFILE` (engaged the whole episode) or `PROFILE@START-END[,START-END...]`, e.g. `novice@4-9,14-18`.
    pub fn parse(text: &str) -> anyhow::Result<Self> {
        let (name, windows) = match text.split_once('@') {
            Some((name, spans)) => (name, spans.split(',').map(parse_window).collect::<anyhow::Result<Vec<_>>>()?),
            None => (text, vec![[0.0, f32::INFINITY]]),
        };
        let profile = OperatorProfile::parse(name)?;
        let mut sorted = windows.clone();
        sorted.sort_by(|a, b| a[0].total_cmp(&b[0]));
        if sorted.windows(2).any(|w| w[1][0] < w[0][1]) {
            anyhow::bail!("take-over windows `{text}` overlap");
        }
        Ok(Self { profile, profile_name: name.to_string(), windows: sorted })
    }

    pub fn engaged(&self, time_s: f32) -> bool {
        self.windows.iter().any(|[start, end]| time_s >= *start && time_s < *end)
    }
}

fn parse_window(span: &str) -> anyhow::Result<[f32; 2]> {
    let bad = || anyhow::anyhow!("take-over window `{span}` is not START-END in seconds (e.g. 4-9.5)");
    let (a, b) = span.split_once('-').ok_or_else(bad)?;
    let (start, end): (f32, f32) = (a.trim().parse().map_err(|_| bad())?, b.trim().parse().map_err(|_| bad())?);
    if !(start.is_finite() && end.is_finite() && 0.0 <= start && start < end) {
        return Err(bad());
    }
    Ok([start, end])
}

/// The expert a simulated operator of this side imitates, as that side's teleop channels.
pub trait OperatedSide: Side {
    fn expert_channels(profile: OperatorProfile, seed: u64) -> ExpertChannels;
}

impl OperatedSide for BaseSide {
    fn expert_channels(profile: OperatorProfile, seed: u64) -> ExpertChannels {
        ExpertChannels::Base { expert: BaseExpert::new(), hand: Operator::new(profile, seed ^ 0xBA5E) }
    }
}

impl OperatedSide for ArmSide {
    fn expert_channels(profile: OperatorProfile, seed: u64) -> ExpertChannels {
        ExpertChannels::Arm { expert: ArmExpert::new(), hand: Operator::new(profile, seed ^ 0xA2A) }
    }
}

/// A side's expert and the operator's hand that its commands go through.
pub enum ExpertChannels {
    /// `a_quad` on the base channels `vx vy wz pitch height`.
    Base { expert: BaseExpert, hand: Operator<5> },
    /// The end-effector target in the arm base frame on the arm channels `x y z qx qy qz qw gripper`; the
    /// expert plans at the policy rate, as it does everywhere.
    Arm { expert: ArmExpert, hand: Operator<8> },
}

/// The arm teleop channels in the order of [`target_channels`].
const ARM_CHANNELS: [&str; 8] = ["x", "y", "z", "qx", "qy", "qz", "qw", "gripper"];

impl ExpertChannels {
    /// What the operator sets on this operator tick (nothing before the first command made it through the
    /// operator's latency, or while the arm expert has nothing new).
    fn events(&mut self, world: &SimWorld) -> Vec<TeleopEvent> {
        let dt = DT * OPERATOR_EVERY as f32;
        match self {
            ExpertChannels::Base { expert, hand } => {
                let a_quad = expert.act(world);
                hand.filter(world.time_s, a_quad, dt)
                    .map(|c| set(&falcon_agent_base::teleop::CHANNELS, &c))
                    .unwrap_or_default()
            }
            ExpertChannels::Arm { expert, hand } => {
                if !world.steps.is_multiple_of(POLICY_EVERY) {
                    return Vec::new();
                }
                let Some(target) = expert.act(world) else { return Vec::new() };
                let dt = DT * POLICY_EVERY as f32;
                hand.filter(world.time_s, target_channels(&target), dt)
                    .map(|c| set(&ARM_CHANNELS, &c))
                    .unwrap_or_default()
            }
        }
    }
}

fn set(names: &[&str], values: &[f32]) -> Vec<TeleopEvent> {
    names.iter().zip(values).map(|(n, v)| TeleopEvent::Set(n.to_string(), *v)).collect()
}

/// A simulated operator of one side in the loop.
pub struct SimulatedOperator {
    channels: ExpertChannels,
    plan: Option<TakeoverPlan>,
    session: u64,
    seq: u64,
}

impl SimulatedOperator {
    /// Drives the side for the whole episode in place of its program (`--control teleop`).
    pub fn replacing<S: OperatedSide>(profile: OperatorProfile, seed: u64) -> Self {
        Self { channels: S::expert_channels(profile, seed), plan: None, session: seed, seq: 0 }
    }

    /// Takes the side over from its policy within the plan's windows.
    pub fn taking_over<S: OperatedSide>(plan: TakeoverPlan, seed: u64) -> Self {
        Self { channels: S::expert_channels(plan.profile, seed), plan: Some(plan), session: seed, seq: 0 }
    }

    /// This operator tick's events for a side under `--control teleop`.
    pub fn events(&mut self, world: &SimWorld) -> Vec<TeleopEvent> {
        self.channels.events(world)
    }

    /// This operator tick's message to a policy-driven side, as `falcon teleop` sends it: engaged inside the
    /// plan's windows (the expert consulted only then: a person starts working the controls on taking over),
    /// a heartbeat with no events outside them.
    pub fn input(&mut self, world: &SimWorld, now_ns: u64) -> OperatorInput {
        let engaged = self.plan.as_ref().is_none_or(|p| p.engaged(world.time_s));
        let events = if engaged { self.channels.events(world) } else { Vec::new() };
        self.seq += 1;
        OperatorInput {
            session: self.session,
            seq: self.seq,
            stamp_ns: now_ns,
            engaged,
            events: events.iter().filter_map(TeleopEvent::to_wire).collect(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plans_parse_with_their_windows_and_bad_ones_are_refused_by_what_is_wrong() {
        let whole = TakeoverPlan::parse("skilled").unwrap();
        assert!(whole.engaged(0.0) && whole.engaged(1e6));
        let plan = TakeoverPlan::parse("novice@9-12,2-4.5").unwrap();
        assert_eq!(plan.windows, vec![[2.0, 4.5], [9.0, 12.0]]);
        assert!(!plan.engaged(1.99) && plan.engaged(2.0) && plan.engaged(4.49) && !plan.engaged(4.5));
        assert!(plan.engaged(11.0) && !plan.engaged(12.0));
        for (text, says) in [
            ("nobody", "unknown operator profile"),
            ("novice@4", "not START-END"),
            ("novice@5-3", "not START-END"),
            ("novice@2-6,5-8", "overlap"),
        ] {
            let err = TakeoverPlan::parse(text).unwrap_err().to_string();
            assert!(err.contains(says), "{text}: {err}");
        }
    }
}
