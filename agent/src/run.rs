//! A side on Zenoh: subscribe its inputs, tick [`SideControl`] at the driver rate, publish its commands,
//! report status, and leave the side holding on exit.

use std::time::{Duration, Instant};

use falcon_common::cli::Runtime;
use falcon_common::msg::{EpisodeControl, SideStatus};

use crate::control::{Control, SideControl};
use crate::inputs::AgentInputs;
use crate::pace::Pacer;
use crate::runner::Inference;
use crate::side::Side;
use crate::takeover::OperatorLink;
use crate::teleop::{TeleopInput, TeleopSession};

/// Who drives the side of a running agent program.
pub enum Driver<S: Side> {
    Policy(Box<dyn crate::policy::Policy<crate::Observation<S::State>, S::Action>>),
    Teleop(Box<dyn TeleopInput>),
}

/// Runs until shutdown (or a teleop `quit`); leaves the side holding.
pub fn run<S: Side>(rt: Runtime, driver: Driver<S>) -> anyhow::Result<()> {
    let node = &rt.node;
    let clock = node.clock().clone();
    let inputs = AgentInputs::<S::State>::subscribe(node, &S::CAMERAS, &rt.config.cameras, S::state_key(node.keys()))?;
    let outputs = S::outputs(node, &rt.config)?;
    // A policy-driven side listens for an operator who may take it over; a replaced one has none but itself.
    let (control, mut session, operator) = match driver {
        Driver::Policy(policy) => {
            let link = OperatorLink::subscribe(node, S::operator_key(node.keys()), S::TELEOP_ROLE)?;
            (Control::Policy(policy), None, Some(link))
        }
        Driver::Teleop(input) => (Control::Teleop, Some(TeleopSession::new(node, input)?), None),
    };
    let status_out = node.publisher::<SideStatus>(S::status_key(node.keys()))?;
    let episode_out = node.publisher::<EpisodeControl>(S::episode_key(node.keys()))?;
    let mut status_seq = 0;
    let mut last_command = None;
    // The operator's view when an operator replaces the agent at a terminal (`--control teleop`).
    let mut view = match &session {
        Some(s) if crate::teleop::operator::wants_view() => crate::teleop::view::Screen::open().map(|screen| {
            let log = crate::teleop::operator::default_log_file(S::NAME).display().to_string();
            (screen, crate::teleop::operator::view_context::<S>(&rt.config, &s.describe(), Some(log)))
        }),
        _ => None,
    };
    let mut side = SideControl::<S>::new(&rt.config, control, Inference::for_clock(&rt.config.clock))?;
    let mut pacer = Pacer::new(&clock, S::driver_hz(&rt.config));
    let mut latent_gate = LatentGate::new(&rt.config, &clock);
    let mut last_status = Instant::now() - Duration::from_secs(1);
    let mut resets_seen = inputs.resets();

    while let Some(now) = pacer.wait(&clock, &rt.shutdown) {
        if inputs.resets() != resets_seen {
            resets_seen = inputs.resets();
            side.reset();
            tracing::info!(side = S::NAME, "new episode: plan, history and set-points forgotten");
        }
        let events = match session.as_mut() {
            Some(session) => session.poll(now, &rt.shutdown)?,
            None => Vec::new(),
        };
        if let Some(link) = &operator {
            if let Some(switch) = side.offer_operator(now, link.alive(), link.take()) {
                // On the side's episode key, so a recording shows who drove when.
                let to = switch.to;
                episode_out.put(&EpisodeControl::Handover {
                    side: S::NAME.into(),
                    to,
                    reason: switch.reason.into(),
                    stamp_ns: now,
                })?;
            }
        }
        if let Some(gate) = latent_gate.as_mut() {
            gate.wait(now, &inputs, &clock, &rt.shutdown);
        }
        let perception = inputs.perceive();
        let outcome = side.tick(now, &perception, &events);
        if let Some(command) = &outcome.command {
            S::publish(&outputs, command)?;
            last_command = Some(command.clone());
        }
        if last_status.elapsed() >= Duration::from_millis(200) {
            last_status = Instant::now();
            status_seq += 1;
            let alive = operator.as_ref().is_some_and(|l| l.alive());
            let report = side.side_status(status_seq, now, last_command.as_ref(), perception.latent.as_ref(), alive);
            status_out.put(&report)?;
            if let (Some((screen, context)), Some(session)) = (view.as_mut(), session.as_ref()) {
                context.estop = session.estop_engaged();
                context.status_age_ms = Some(0.0);
                screen.draw(&crate::teleop::view::render(context, Some(&report)))?;
            }
            let mut status = side.status();
            let (latent_seq, latent_updates) = inputs.latent_progress();
            status["latent_seq"] = latent_seq.into();
            status["latent_updates"] = latent_updates.into();
            status["episode_resets"] = resets_seen.into();
            status["last_command"] = format!("{:?}", outcome.command).into();
            status["loop"] = pacer.summary().into();
            if let Some(gate) = &latent_gate {
                status["latent_waits_timed_out"] = gate.timeouts.into();
            }
            node.set_status(status);
        }
    }

    // Hold before exit, a few times so the robot's driver sees one for sure.
    for _ in 0..3 {
        if let Some(hold) = side.hold(clock.now_ns()) {
            S::publish(&outputs, &hold)?;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    tracing::info!(side = S::NAME, loop_stats = %pacer.summary(), "side stopped, holding");
    Ok(())
}

/// On the simulator's clock (lockstep) with `z_t` required: at the first tick of every latent period, the step
/// the coordinator computes `z_t` at (it paces itself on the same clock), the side waits, while the clock stays
/// on that step, for that `z_t` before it perceives, so it acts on the `z_t` of that step as the in-process evaluation does, whatever the hosts'
/// speed (the simulator waits for the side's answer meanwhile). A `z_t` that does not come within
/// [`LatentGate::PATIENCE`] of wall time is not waited for longer (the coordinator publishes none while an
/// input is stale, e.g. at a run's first step); after [`LatentGate::ABSENT_AFTER`] such steps in a row the
/// coordinator counts as gone and the side waits again only once a new `z_t` arrives, so a stopped coordinator
/// slows the run a few times, not every step (the safety monitor sees its `z_t` go stale).
struct LatentGate {
    period_ns: u64,
    last_period: Option<u64>,
    /// Due steps in a row whose `z_t` did not come, and the stamp waited for last.
    missed: u32,
    missed_at: u64,
    timeouts: u64,
}

impl LatentGate {
    const PATIENCE: Duration = Duration::from_secs(5);
    const ABSENT_AFTER: u32 = 3;

    fn new(config: &falcon_common::config::FalconConfig, clock: &falcon_common::Clock) -> Option<Self> {
        (clock.is_simulated() && config.safety.require_latent).then(|| Self {
            period_ns: (1e9 / config.rates.latent_hz).round() as u64,
            last_period: None,
            missed: 0,
            missed_at: 0,
            timeouts: 0,
        })
    }

    fn wait<S: falcon_common::WireMessage + Clone + Send + 'static>(
        &mut self,
        now: u64,
        inputs: &AgentInputs<S>,
        clock: &falcon_common::Clock,
        shutdown: &falcon_common::cli::Shutdown,
    ) {
        let period = now / self.period_ns;
        if self.last_period == Some(period) {
            return;
        }
        self.last_period = Some(period);
        if self.missed >= Self::ABSENT_AFTER {
            if !inputs.has_latent_since(self.missed_at) {
                return; // still gone
            }
            self.missed = 0;
            tracing::info!("z_t is back: waiting for each step's z_t again");
        }
        let started = Instant::now();
        while !inputs.has_latent_since(now) {
            // Only while the step lasts: a simulator clock that runs on by itself (not lockstep) never waits
            // for this side, so waiting there would only delay its safety reactions.
            if clock.now_ns() != now {
                return;
            }
            if started.elapsed() > Self::PATIENCE || shutdown.requested() {
                self.timeouts += 1;
                self.missed += 1;
                self.missed_at = now;
                if self.missed == Self::ABSENT_AFTER {
                    tracing::warn!(
                        now,
                        "no z_t for {} steps of simulated time: not waiting for it until one comes",
                        self.missed
                    );
                }
                return;
            }
            std::thread::sleep(Duration::from_micros(100));
        }
        self.missed = 0;
    }
}
