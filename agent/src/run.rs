//! A side on Zenoh: subscribe its inputs, tick [`SideControl`] at the driver rate, publish its commands,
//! report status, and leave the side holding on exit.

use std::time::{Duration, Instant};

use falcon_common::cli::Runtime;

use crate::control::{Control, SideControl};
use crate::inputs::AgentInputs;
use crate::pace::Pacer;
use crate::runner::Inference;
use crate::side::Side;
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
    let (control, mut session) = match driver {
        Driver::Policy(policy) => (Control::Policy(policy), None),
        Driver::Teleop(input) => (Control::Teleop, Some(TeleopSession::new(node, input)?)),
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
        let outcome = side.tick(now, &inputs.perceive(), &events);
        if let Some(command) = &outcome.command {
            S::publish(&outputs, command)?;
        }
        if last_status.elapsed() >= Duration::from_millis(200) {
            last_status = Instant::now();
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
