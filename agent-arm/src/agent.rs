//! The arm agent's control loop: watch inputs, run the policy (or take teleop targets), interpolate at the
//! driver rate and publish end-effector set-points, with their IK joint targets.

use std::time::{Duration, Instant};

use falcon_common::agent::{AgentInputs, Policy, PolicyRunner, PolicyStep, PolicyTicker, TeleopSession};
use falcon_common::cli::Runtime;
use falcon_common::msg::{ArmJointCommand, ArmState, ArmTarget, Camera, CommandSource};
use falcon_common::rate::RateLoop;
use falcon_common::safety::{SafetyMonitor, SafetyState, StopReason};
use falcon_common::teleop::TeleopInput;

use crate::driver::ArmDriver;
use crate::joint_driver::JointDriver;
use crate::kinematics::ArmKinematics;
use crate::teleop::ArmTeleop;
use crate::{ArmAction, ArmObservation};

/// The arm side's own cameras (paper Sec. IV-B).
pub const CAMERAS: [Camera; 2] = [Camera::Wrist, Camera::Body];

pub enum Control {
    Policy(Box<dyn Policy<ArmObservation, ArmAction>>),
    Teleop(Box<dyn TeleopInput>),
}

/// Runs until shutdown (or a teleop `quit`); leaves the arm holding its pose.
pub fn run(rt: Runtime, control: Control) -> anyhow::Result<()> {
    let node = &rt.node;
    let keys = node.keys().clone();
    let clock = node.clock().clone();
    let inputs = AgentInputs::<ArmState>::subscribe(node, &CAMERAS, &rt.config.cameras, keys.arm_state())?;
    let target_pub = node.publisher::<ArmTarget>(keys.arm_target())?;
    let joint_pub = node.publisher::<ArmJointCommand>(keys.arm_joint_cmd())?;
    let kinematics = match &rt.config.agent_arm.urdf {
        Some(path) => ArmKinematics::from_urdf_path(path)?,
        None => ArmKinematics::embedded()?,
    };
    let mut joints = JointDriver::new(kinematics, [0.0; falcon_common::msg::ARM_JOINTS]);
    let mut driver = ArmDriver::new(rt.config.limits.arm.clone());
    let mut monitor = SafetyMonitor::new(node.role());
    let mut ticker = PolicyTicker::new(rt.config.rates.policy_hz);
    let mut rate = RateLoop::new(rt.config.rates.arm_driver_hz);
    let dt = rate.period().as_secs_f32();

    let (mut runner, mut teleop) = match control {
        Control::Policy(policy) => {
            tracing::info!(policy = %policy.name(), hash = %policy.checkpoint_hash(), "arm agent driving from its policy");
            (Some(PolicyRunner::spawn(policy)), None)
        }
        Control::Teleop(input) => {
            (None, Some((TeleopSession::new(node, input)?, ArmTeleop::new(rt.config.limits.arm.gripper))))
        }
    };
    let mut last_status = Instant::now() - Duration::from_secs(1);

    while !rt.shutdown.requested() {
        rate.wait();
        let now = clock.now_ns();
        let policy_mode = runner.is_some();
        let mut reasons = inputs.stop_reasons(now, &rt.config.safety, policy_mode);
        if let Some((state, _)) = inputs.state.get() {
            driver.observe(&state);
            joints.observe(&state);
        }

        if let Some((session, teleop)) = teleop.as_mut() {
            if let Some(current) = driver.setpoint() {
                teleop.seed(current);
            }
            session.poll(now, &rt.shutdown, |event| teleop.apply(event))?;
            if let Some(target) = teleop.target(dt) {
                driver.set_goal(target, CommandSource::Teleop);
            }
            // The human replaces the policy; the measured state still seeds the set-point.
            reasons.remove(&StopReason::StateStale);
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
        let target = driver.step(state, dt, now);
        if let Some(target) = &target {
            target_pub.put(target)?;
            joint_pub.put(&joints.step(target))?;
        }

        if last_status.elapsed() >= Duration::from_millis(200) {
            last_status = Instant::now();
            node.set_status(serde_json::json!({
                "safety": state,
                "reasons": monitor.reasons().map(|r| r.to_string()).collect::<Vec<_>>(),
                "setpoint": target.map(|t| t.pose.position),
                "latent_seq": inputs.latent.get().map(|(z, _)| z.seq),
                "latent_updates": inputs.latent.updates(),
                "clamped": driver.clamped,
                "rejected": driver.rejected,
                "ik_failures": joints.ik_failures,
                "policy_inference_ms": runner.as_ref().map(|r| r.last_inference_ms),
                "policy_skipped_late": runner.as_ref().map(|r| r.skipped_late()),
                "loop": rate.stats.summary(),
            }));
        }
    }

    // Hold before exit: the last set-point, marked as a safety hold.
    for _ in 0..3 {
        if let Some(hold) = driver.step(SafetyState::SafeStop, dt, clock.now_ns()) {
            target_pub.put(&hold)?;
            joint_pub.put(&joints.step(&hold))?;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    tracing::info!(loop_stats = %rate.stats.summary(), "arm side stopped");
    Ok(())
}

fn observe(inputs: &AgentInputs<ArmState>, tick: u64, now: u64) -> Option<ArmObservation> {
    let (state, _) = inputs.state.get()?;
    Some(ArmObservation {
        tick,
        stamp_ns: now,
        wrist: inputs.camera(Camera::Wrist),
        body: inputs.camera(Camera::Body),
        state,
        latent: inputs.latent.get().map(|(z, _)| z),
    })
}
