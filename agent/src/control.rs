//! One driver tick of a side: stop reasons from what it perceives, its policy or its operator, the safety
//! monitor, the driver. The Zenoh loop ([`crate::run`]) and in-process evaluation call this same code, so an
//! evaluation score measures what deploys.

use std::collections::BTreeSet;

use falcon_common::config::FalconConfig;
use falcon_common::msg::{CommandSource, ControlHolder, OperatorInput};
use falcon_common::safety::{SafetyMonitor, SafetyState, StopReason};

use crate::observation::Observation;
use crate::perception::Received;
use crate::perception::{Driving, Perception};
use crate::policy::Policy;
use crate::runner::{Inference, PolicyRunner, PolicyStep, PolicyTicker};
use crate::side::{Side, SideDriver, TeleopMapping};
use crate::takeover::{Arbiter, Switch};
use crate::teleop::TeleopEvent;

/// Who decides a side's goals.
pub enum Control<S: Side> {
    Policy(Box<dyn Policy<Observation<S::State>, S::Action>>),
    /// A human, through the side's teleop mapping (the events come from a [`crate::teleop::TeleopSession`] or a
    /// simulated operator).
    Teleop,
}

enum Controller<S: Side> {
    // Boxed: the runner is large and the teleop variant small.
    Policy { runner: Box<PolicyRunner<Observation<S::State>, S::Action>>, ticker: PolicyTicker },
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
    /// Who drives a policy-controlled side: its policy or an operator who took it over.
    arbiter: Arbiter,
    /// The operator's mapping while it holds a policy-controlled side (fresh at each take-over, seeded from
    /// where the driver is then) and the events it applies on the next tick.
    takeover: Option<S::Teleop>,
    operator_events: Vec<TeleopEvent>,
}

impl<S: Side> SideControl<S> {
    /// `inference` says when chunks land: in the background on the wall clock, within the tick on sim time.
    pub fn new(config: &FalconConfig, control: Control<S>, inference: Inference) -> anyhow::Result<Self> {
        let controller = match control {
            Control::Policy(policy) => {
                tracing::info!(side = S::NAME, policy = %policy.name(), hash = %policy.checkpoint_hash(),
                    needs_latent = policy.needs_latent(), "side driven by its policy");
                Controller::Policy {
                    runner: Box::new(PolicyRunner::spawn(policy, inference)),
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
            arbiter: Arbiter::new(&config.safety),
            takeover: None,
            operator_events: Vec::new(),
        })
    }

    /// What the side's own controller needs to run (a taken-over side is driven as under teleop).
    pub fn driving(&self) -> Driving {
        match &self.controller {
            Controller::Policy { .. } if self.arbiter.holder() == ControlHolder::Operator => Driving::Teleop,
            Controller::Policy { runner, .. } => Driving::Policy { needs_latent: runner.needs_latent() },
            Controller::Teleop(_) => Driving::Teleop,
        }
    }

    /// Who drives the side now.
    pub fn holder(&self) -> ControlHolder {
        match &self.controller {
            Controller::Policy { .. } => self.arbiter.holder(),
            Controller::Teleop(_) => ControlHolder::Teleop,
        }
    }

    /// Switches between policy and operator so far.
    pub fn switches(&self) -> u64 {
        self.arbiter.switches()
    }

    /// Offers what an operator of this side sent since the last tick and whether its program is alive (call
    /// before [`tick`](Self::tick)). A policy-controlled side is the operator's while it has engaged and is
    /// heard ([`Arbiter`]); a side under `--control teleop` has no policy to take over from and ignores this.
    /// Returns the switch it made, for the caller to log and publish.
    pub fn offer_operator(
        &mut self,
        now_ns: u64,
        operator_alive: bool,
        inputs: Vec<Received<OperatorInput>>,
    ) -> Option<Switch> {
        if matches!(self.controller, Controller::Teleop(_)) {
            return None;
        }
        let (switch, events) = self.arbiter.update(now_ns, operator_alive, inputs);
        if let Some(s) = &switch {
            tracing::info!(side = S::NAME, to = s.to.name(), reason = s.reason, "control switch");
            // The goal of whoever drove before must not carry over (a base velocity would), so the driver holds
            // until the new holder sets one; the operator's mapping starts from where the driver is.
            self.driver.clear_goal();
            self.takeover = (s.to == ControlHolder::Operator).then(|| S::teleop(&self.config));
        }
        self.operator_events = events.into_iter().map(TeleopEvent::from_wire).collect();
        switch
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
        let holder = self.holder();
        match &mut self.controller {
            Controller::Teleop(mapping) => operate::<S>(&mut self.driver, mapping, events, self.dt),
            Controller::Policy { runner, ticker } => {
                // The policy runs whoever drives, on its own stop reasons, so hand-back finds it current.
                let clear = match holder {
                    ControlHolder::Operator => {
                        let policy = Driving::Policy { needs_latent: runner.needs_latent() };
                        perception.stop_reasons(now_ns, &self.safety, policy).is_empty()
                    }
                    _ => reasons.is_empty(),
                };
                let step = runner.step(ticker, now_ns, clear, |tick| perception.observation(tick, now_ns));
                match holder {
                    ControlHolder::Operator => {
                        let mapping = self.takeover.get_or_insert_with(|| S::teleop(&self.config));
                        operate::<S>(&mut self.driver, mapping, &self.operator_events, self.dt);
                        self.operator_events.clear();
                    }
                    ControlHolder::HandingBack => {
                        reasons.insert(StopReason::HandingBack);
                    }
                    _ => match step {
                        PolicyStep::Act(action) => self.driver.set_goal(action, CommandSource::Policy),
                        PolicyStep::Hold => self.driver.clear_goal(),
                        PolicyStep::NotDue => {}
                    },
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
        if self.takeover.is_some() {
            self.takeover = Some(S::teleop(&self.config));
        }
    }

    /// What the side reports on its status key: who drives it, its safety state, its last command and what it
    /// knows of `z_t` (the operator's terminal view shows it).
    pub fn side_status(
        &self,
        seq: u64,
        now_ns: u64,
        last_command: Option<&S::Command>,
        latent: Option<&Received<falcon_common::msg::Latent>>,
        operator_alive: bool,
    ) -> falcon_common::msg::SideStatus {
        let (command, command_source) = match last_command.map(S::command_values) {
            Some((values, source)) => (values, Some(source)),
            None => (Vec::new(), None),
        };
        let phase = latent.and_then(|z| {
            let (k, belief) = z.value.rho.iter().enumerate().max_by(|a, b| a.1.total_cmp(b.1))?;
            Some((k as u8, *belief))
        });
        falcon_common::msg::SideStatus {
            seq,
            stamp_ns: now_ns,
            control: self.holder(),
            holding: self.monitor.state() == SafetyState::SafeStop,
            reasons: self.monitor.reasons().map(|r| r.to_string()).collect(),
            command,
            command_source,
            latent_age_ms: latent.map(|z| now_ns.saturating_sub(z.received_ns) as f32 / 1e6),
            phase,
            progress: latent.map(|z| z.value.progress),
            switches: self.switches(),
            operator_alive,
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
            "control": self.holder().name(),
            "control_switches": self.switches(),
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

/// One tick of an operator's mapping: seeded from where the driver is, the events applied, its goal set.
fn operate<S: Side>(driver: &mut S::Driver, mapping: &mut S::Teleop, events: &[TeleopEvent], dt: f32) {
    if let Some(current) = driver.current() {
        mapping.seed(current);
    }
    for event in events {
        if !mapping.apply(event) {
            tracing::warn!(side = S::NAME, "teleop event {event:?} has no meaning on this side");
        }
    }
    if let Some(goal) = mapping.goal(dt) {
        driver.set_goal(goal, CommandSource::Teleop);
    }
}
