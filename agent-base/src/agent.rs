//! The base agent's control loop: watch inputs, run the policy (or take teleop set-points), drive.

use std::time::{Duration, Instant};

use falcon_common::agent::{AgentInputs, Policy, PolicyRunner, PolicyStep, PolicyTicker, TeleopSession};
use falcon_common::cli::Runtime;
use falcon_common::msg::{BaseCommand, BaseState, Camera, CommandSource};
use falcon_common::rate::RateLoop;
use falcon_common::safety::{SafetyMonitor, SafetyState, StopReason};
use falcon_common::teleop::TeleopInput;

use crate::driver::BaseDriver;
use crate::teleop::BaseTeleop;
use crate::{BaseAction, BaseObservation};

/// The base side's own cameras (paper Sec. IV-B).
pub const CAMERAS: [Camera; 2] = [Camera::Head, Camera::Body];

/// Who decides the base's set-points.
pub enum Control {
    Policy(Box<dyn Policy<BaseObservation, BaseAction>>),
    Teleop(Box<dyn TeleopInput>),
}

/// Runs until shutdown (or a teleop `quit`); leaves the base commanded to zero velocity.
pub fn run(rt: Runtime, control: Control) -> anyhow::Result<()> {
    let node = &rt.node;
    let keys = node.keys().clone();
    let clock = node.clock().clone();
    let inputs = AgentInputs::<BaseState>::subscribe(node, &CAMERAS, &rt.config.cameras, keys.base_state())?;
    let cmd_pub = node.publisher::<BaseCommand>(keys.base_cmd())?;
    let mut driver = BaseDriver::new(rt.config.limits.base.clone());
    let mut monitor = SafetyMonitor::new(node.role());
    let mut ticker = PolicyTicker::new(rt.config.rates.policy_hz);
    let mut rate = RateLoop::new(rt.config.rates.base_cmd_hz);
    let dt = rate.period().as_secs_f32();

    let (mut runner, mut teleop) = match control {
        Control::Policy(policy) => {
            tracing::info!(policy = %policy.name(), hash = %policy.checkpoint_hash(), "base agent driving from its policy");
            (Some(PolicyRunner::spawn(policy)), None)
        }
        Control::Teleop(input) => {
            (None, Some((TeleopSession::new(node, input)?, BaseTeleop::new(rt.config.limits.base.clone()))))
        }
    };
    let mut last_status = Instant::now() - Duration::from_secs(1);
    let mut last_cmd = None;

    while !rt.shutdown.requested() {
        rate.wait();
        let now = clock.now_ns();
        let policy_mode = runner.is_some();
        let mut reasons = inputs.stop_reasons(now, &rt.config.safety, policy_mode);
        if !policy_mode {
            // A human drives this side: own state and perception are the operator's concern.
            reasons.remove(&StopReason::StateStale);
        }
        if let Some((state, _)) = inputs.state.get() {
            driver.observe(&state);
        }

        if let Some((session, teleop)) = teleop.as_mut() {
            session.poll(now, &rt.shutdown, |event| teleop.apply(event))?;
            driver.set_goal(teleop.setpoint(dt), CommandSource::Teleop);
        }

        if let Some(runner) = runner.as_mut() {
            match runner.step(&mut ticker, now, reasons.is_empty(), |tick| observe(&inputs, tick, now)) {
                PolicyStep::Act(action) => driver.set_goal(action, CommandSource::Policy),
                PolicyStep::Hold => driver.clear_goal(),
                PolicyStep::NotDue => {}
            }
        }
        if !driver.has_goal() {
            reasons.insert(StopReason::NoCommand);
        }
        let state = monitor.update(reasons);
        let cmd = driver.command(state, now);
        cmd_pub.put(&cmd)?;
        last_cmd = Some(cmd);

        if last_status.elapsed() >= Duration::from_millis(200) {
            last_status = Instant::now();
            node.set_status(serde_json::json!({
                "safety": state,
                "reasons": monitor.reasons().map(|r| r.to_string()).collect::<Vec<_>>(),
                "command": cmd.as_array(),
                "latent_seq": inputs.latent.get().map(|(z, _)| z.seq),
                "latent_updates": inputs.latent.updates(),
                "clamped": driver.clamped,
                "rejected": driver.rejected,
                "policy_inference_ms": runner.as_ref().map(|r| r.last_inference_ms),
                "policy_skipped_late": runner.as_ref().map(|r| r.skipped_late()),
                "loop": rate.stats.summary(),
            }));
        }
    }

    // Stop before exit: a few zero-velocity commands at the held pose so the LLC sees one for sure.
    for _ in 0..3 {
        let hold = driver.command(SafetyState::SafeStop, clock.now_ns());
        cmd_pub.put(&hold)?;
        std::thread::sleep(Duration::from_millis(10));
    }
    tracing::info!(last = ?last_cmd.map(|c| c.as_array()), loop_stats = %rate.stats.summary(), "base side stopped");
    Ok(())
}

fn observe(inputs: &AgentInputs<BaseState>, tick: u64, now: u64) -> Option<BaseObservation> {
    let (state, _) = inputs.state.get()?;
    Some(BaseObservation {
        tick,
        stamp_ns: now,
        head: inputs.camera(Camera::Head),
        body: inputs.camera(Camera::Body),
        state,
        latent: inputs.latent.get().map(|(z, _)| z),
    })
}
