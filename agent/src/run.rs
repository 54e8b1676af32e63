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
    let outputs = S::outputs(node)?;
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
    let mut side = SideControl::<S>::new(&rt.config, control, Inference::for_clock(rt.config.clock.source))?;
    let mut pacer = Pacer::new(&clock, S::driver_hz(&rt.config));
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
