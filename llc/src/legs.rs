//! The controller on the wire: a loop at `llc.joint_hz` that reads the newest base state and `a_quad` and
//! publishes the leg joint commands. It runs as the base agent's low-level driver ([`LegThread`], its own
//! thread fed by the agent's commands in-process) and as its own program ([`run_standalone`], `falcon llc`,
//! fed by the base agent over Zenoh) for a robot whose legs are driven from another computer.

use std::path::Path;
use std::thread::JoinHandle;

use falcon_common::cli::{Runtime, Shutdown};
use falcon_common::config::FalconConfig;
use falcon_common::msg::{BaseCommand, BaseState, LegJointCommand};
use falcon_common::pace::Pacer;
use falcon_common::transport::{Latest, Node, Publisher, Subscription};
use falcon_common::Clock;

use crate::controller::LlcCounters;
use crate::LlcController;

/// What a loop did, printed when it stops.
#[derive(Debug, Clone)]
pub struct LegLoopSummary {
    pub rate: String,
    pub counters: LlcCounters,
    /// Cycles skipped because no fresh state had arrived (nothing is sent then).
    pub no_state_cycles: u64,
}

impl std::fmt::Display for LegLoopSummary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let c = &self.counters;
        write!(
            f,
            "{}; {} joint cycles, {} policy steps, {} on the standing command (stale a_quad), {} clipped actions, \
             {} clamped targets, {} falls, {} policy errors, {} cycles without a fresh state",
            self.rate,
            c.joint_cycles,
            c.policy_steps,
            c.stale_command_steps,
            c.clipped_actions,
            c.clamped_targets,
            c.falls,
            c.policy_errors,
            self.no_state_cycles
        )
    }
}

struct LegLoop {
    llc: LlcController,
    state: Latest<BaseState>,
    command: Latest<BaseCommand>,
    publisher: Publisher<LegJointCommand>,
    clock: Clock,
    joint_hz: f64,
    state_timeout_ns: u64,
}

impl LegLoop {
    fn run(mut self, shutdown: &Shutdown, status: Option<&Node>) -> anyhow::Result<LegLoopSummary> {
        let mut pacer = Pacer::new(&self.clock, self.joint_hz);
        let (mut commands_seen, mut no_state_cycles, mut last_status_ns) = (0u64, 0u64, 0u64);
        while let Some(now) = pacer.wait(&self.clock, shutdown) {
            if self.command.updates() != commands_seen {
                commands_seen = self.command.updates();
                if let Some((c, received)) = self.command.get() {
                    self.llc.set_command(c, received);
                }
            }
            // Without a fresh measured state the controller does not know where the legs are: it sends
            // nothing (the motors' own timeout holds), never a command computed from an old pose.
            match self.state.get() {
                Some((s, received)) if now.saturating_sub(received) <= self.state_timeout_ns => {
                    self.publisher.put(&self.llc.tick(&s, now))?;
                }
                _ => no_state_cycles += 1,
            }
            if let Some(node) = status {
                if now.saturating_sub(last_status_ns) >= 1_000_000_000 {
                    last_status_ns = now;
                    node.set_status(serde_json::json!({
                        "llc": { "mode": self.llc.mode(), "counters": self.llc.counters(),
                                 "no_state_cycles": no_state_cycles }
                    }));
                }
            }
        }
        Ok(LegLoopSummary { rate: pacer.summary(), counters: self.llc.counters(), no_state_cycles })
    }
}

/// The robot description the base side uses.
fn robot(config: &FalconConfig) -> anyhow::Result<falcon_robot::RobotModel> {
    match &config.agent_base.urdf {
        Some(path) => falcon_robot::RobotModel::from_urdf_path(path),
        None => falcon_robot::RobotModel::embedded(),
    }
}

fn leg_loop(
    node: &Node,
    config: &FalconConfig,
    checkpoint: &Path,
    command: Latest<BaseCommand>,
) -> anyhow::Result<(LegLoop, Subscription)> {
    let llc = crate::load_controller(config, &robot(config)?, checkpoint)?;
    let (state, state_sub) = node.subscribe_latest::<BaseState>(node.keys().base_state())?;
    let publisher = node.publisher::<LegJointCommand>(node.keys().base_joint_cmd())?;
    tracing::info!(checkpoint = %checkpoint.display(), policy = %llc.policy_name(), hz = config.llc.joint_hz,
        "leg controller running");
    let lp = LegLoop {
        llc,
        state,
        command,
        publisher,
        clock: node.clock().clone(),
        joint_hz: config.llc.joint_hz,
        state_timeout_ns: config.safety.state_timeout_ms * 1_000_000,
    };
    Ok((lp, state_sub))
}

/// `falcon llc`: runs until shutdown, `a_quad` from the base agent over Zenoh.
pub fn run_standalone(runtime: Runtime, checkpoint: &Path) -> anyhow::Result<LegLoopSummary> {
    let node = &runtime.node;
    let (command, _command_sub) = node.subscribe_latest::<BaseCommand>(node.keys().base_cmd())?;
    let (lp, _state_sub) = leg_loop(node, &runtime.config, checkpoint, command)?;
    lp.run(&runtime.shutdown, Some(node))
}

/// The controller on its own thread inside the base agent: [`send`](Self::send) hands it each `a_quad` the
/// agent's driver sends. Dropping it stops the thread.
pub struct LegThread {
    command: Latest<BaseCommand>,
    clock: Clock,
    stop: Shutdown,
    handle: Option<JoinHandle<anyhow::Result<LegLoopSummary>>>,
    _state_sub: Subscription,
}

impl LegThread {
    pub fn spawn(node: &Node, config: &FalconConfig, checkpoint: &Path) -> anyhow::Result<Self> {
        let command = Latest::new();
        let (lp, state_sub) = leg_loop(node, config, checkpoint, command.clone())?;
        let stop = Shutdown::default();
        let flag = stop.clone();
        let handle = std::thread::Builder::new().name("llc".into()).spawn(move || lp.run(&flag, None))?;
        Ok(Self { command, clock: node.clock().clone(), stop, handle: Some(handle), _state_sub: state_sub })
    }

    pub fn send(&self, command: &BaseCommand) {
        self.command.put(*command, self.clock.now_ns());
    }

    /// Stops the thread and returns what it did.
    pub fn stop(mut self) -> anyhow::Result<LegLoopSummary> {
        self.finish()
    }

    fn finish(&mut self) -> anyhow::Result<LegLoopSummary> {
        self.stop.request();
        match self.handle.take() {
            Some(h) => h.join().map_err(|_| anyhow::anyhow!("the leg controller thread panicked"))?,
            None => anyhow::bail!("the leg controller thread was already stopped"),
        }
    }
}

impl Drop for LegThread {
    fn drop(&mut self) {
        if self.handle.is_some() {
            match self.finish() {
                Ok(summary) => tracing::info!(%summary, "leg controller stopped"),
                Err(e) => tracing::warn!("leg controller: {e:#}"),
            }
        }
    }
}
