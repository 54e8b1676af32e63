//! One driver tick of a side: stop reasons from what it perceives, its policy or its operator, the safety
//! monitor, the driver. The Zenoh loop ([`crate::run`]) and in-process evaluation call this same code, so an
//! evaluation score measures what deploys.

use std::collections::BTreeSet;

use falcon_common::config::FalconConfig;
use falcon_common::msg::CommandSource;
use falcon_common::safety::{SafetyMonitor, SafetyState, StopReason};

use crate::observation::Observation;
use crate::perception::{Driving, Perception};
use crate::policy::Policy;
use crate::runner::{Inference, PolicyRunner, PolicyStep, PolicyTicker};
use crate::side::{Side, SideDriver, TeleopMapping};
use crate::teleop::TeleopEvent;

/// Who decides a side's goals.
pub enum Control<S: Side> {
    Policy(Box<dyn Policy<Observation<S::State>, S::Action>>),
    /// A human, through the side's teleop mapping (the events come from a [`crate::teleop::TeleopSession`] or a
    /// simulated operator).
    Teleop,
}

enum Controller<S: Side> {
    Policy { runner: PolicyRunner<Observation<S::State>, S::Action>, ticker: PolicyTicker },
    Teleop(S::Teleop),
}

/// What one tick decided.
#[derive(Debug, Clone)]
pub struct TickOutcome<C> {
    pub safety: SafetyState,
    pub command: Option<C>,
}

/// A side's control state across ticks.
pub struct SideControl<S: Side> {
    driver: S::Driver,
    controller: Controller<S>,
    monitor: SafetyMonitor,
    safety: falcon_common::config::SafetyConfig,
    /// What a reset rebuilds the operator's mapping from.
    config: FalconConfig,
    dt: f32,
}

impl<S: Side> SideControl<S> {
    /// `inference` says when chunks land: in the background on the wall clock, within the tick on sim time.
    pub fn new(config: &FalconConfig, control: Control<S>, inference: Inference) -> anyhow::Result<Self> {
        let controller = match control {
            Control::Policy(policy) => {
                tracing::info!(side = S::NAME, policy = %policy.name(), hash = %policy.checkpoint_hash(),
                    needs_latent = policy.needs_latent(), "side driven by its policy");
                Controller::Policy {
                    runner: PolicyRunner::spawn(policy, inference),
                    ticker: PolicyTicker::new(config.rates.policy_hz),
                }
            }
            Control::Teleop => Controller::Teleop(S::teleop(config)),
        };
        let role = match controller {
            Controller::Policy { .. } => S::POLICY_ROLE,
            Controller::Teleop(_) => S::TELEOP_ROLE,
        };
        Ok(Self {
            driver: S::driver(config)?,
            controller,
            monitor: SafetyMonitor::new(role),
            safety: config.safety.clone(),
            config: config.clone(),
            dt: (1.0 / S::driver_hz(config)) as f32,
        })
    }

    pub fn driving(&self) -> Driving {
        match &self.controller {
            Controller::Policy { runner, .. } => Driving::Policy { needs_latent: runner.needs_latent() },
            Controller::Teleop(_) => Driving::Teleop,
        }
    }

    /// One driver tick at `now_ns` (program clock) with what the side perceives and the operator's events
    /// since the last tick (ignored under policy control).
    pub fn tick(
        &mut self,
        now_ns: u64,
        perception: &Perception<S::State>,
        events: &[TeleopEvent],
    ) -> TickOutcome<S::Command> {
        let mut reasons: BTreeSet<StopReason> = perception.stop_reasons(now_ns, &self.safety, self.driving());
        if let Some(state) = &perception.state {
            self.driver.observe(&state.value);
        }
        match &mut self.controller {
            Controller::Teleop(mapping) => {
                if let Some(current) = self.driver.current() {
                    mapping.seed(current);
                }
                for event in events {
                    if !mapping.apply(event) {
                        tracing::warn!(side = S::NAME, "teleop event {event:?} has no meaning on this side");
                    }
                }
                if let Some(goal) = mapping.goal(self.dt) {
                    self.driver.set_goal(goal, CommandSource::Teleop);
                }
            }
            Controller::Policy { runner, ticker } => {
                let clear = reasons.is_empty();
                match runner.step(ticker, now_ns, clear, |tick| perception.observation(tick, now_ns)) {
                    PolicyStep::Act(action) => self.driver.set_goal(action, CommandSource::Policy),
                    PolicyStep::Hold => self.driver.clear_goal(),
                    PolicyStep::NotDue => {}
                }
            }
        }
        if !self.driver.has_goal() {
            reasons.insert(StopReason::NoCommand);
        }
        let safety = self.monitor.update(reasons);
        TickOutcome { safety, command: self.driver.step(safety, self.dt, now_ns) }
    }

    /// A new episode: the robot was put back to a new start. Forgets the plan and the observation history,
    /// the driver's set-points and goal, and the operator's jog position, so nothing from the last episode
    /// drives this one; the side commands nothing until its next measured state seeds the driver again.
    pub fn reset(&mut self) {
        self.driver.reset();
        match &mut self.controller {
            Controller::Policy { runner, ticker } => {
                runner.new_episode();
                ticker.restart();
            }
            Controller::Teleop(mapping) => *mapping = S::teleop(&self.config),
        }
    }

    /// The command that holds the side (sent before a program exits).
    pub fn hold(&mut self, now_ns: u64) -> Option<S::Command> {
        self.driver.step(SafetyState::SafeStop, self.dt, now_ns)
    }

    /// Safety state, reasons, driver counters and policy timings, for `falcon status`.
    pub fn status(&self) -> serde_json::Value {
        let mut status = serde_json::json!({
            "safety": self.monitor.state(),
            "reasons": self.monitor.reasons().map(|r| r.to_string()).collect::<Vec<_>>(),
            "driver": self.driver.status(),
        });
        if let Controller::Policy { runner, .. } = &self.controller {
            status["policy_inference_ms"] = runner.last_inference_ms.into();
            status["policy_inferences"] = runner.inferences.into();
            status["policy_failures"] = runner.failures.into();
            status["policy_skipped_late"] = runner.skipped_late().into();
            status["policy_superseded"] = runner.superseded().into();
            status["policy_underruns"] = runner.underruns().into();
            status["policy_warmup_ticks"] = runner.warmup_ticks().into();
        }
        status
    }

    pub fn driver(&self) -> &S::Driver {
        &self.driver
    }
}
