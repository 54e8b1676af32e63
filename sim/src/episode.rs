//! In-process episodes: the world stepped without Zenoh, for fast evaluation and demonstration collection.
//! The arm side goes through the same driver path as the arm agent: end-effector targets -> [`ArmDriver`]
//! (workspace clamp, 100 Hz interpolation) -> [`JointDriver`] (IK) -> joint targets.

use falcon_common::config::FalconConfig;
use falcon_common::msg::{ArmJointCommand, ArmTarget, StageResult};
use falcon_common::safety::SafetyState;
use falcon_robot::{ArmAction, ArmDriver, ArmKinematics, JointDriver};

use crate::experts::{
    ArmExpert, ArmPerturbation, ArmPerturber, BaseExpert, BasePerturbation, Operator, OperatorProfile, Perturber,
};
use crate::sim::{EpisodeSpec, SimWorld, DT};

/// Control rates of the in-process loop, as multiples of the 100 Hz world step.
pub const BASE_EVERY: u64 = 2; // 50 Hz a_quad
pub const POLICY_EVERY: u64 = 10; // 10 Hz policies

#[derive(Debug, Clone)]
pub struct EpisodeReport {
    pub task: String,
    pub region: String,
    pub seed: u64,
    pub success: bool,
    pub reason: String,
    pub stages: Vec<StageResult>,
    pub duration_s: f32,
    pub ik_failures: u64,
    /// World position of the tool centre point and the toy when the episode ended (for failure analysis).
    pub tcp_at_end: [f32; 3],
    pub toy_at_end: [f32; 3],
}

impl EpisodeReport {
    /// Whether the named stage succeeded.
    pub fn succeeded(&self, stage: &str) -> bool {
        self.stages.iter().any(|s| s.stage == stage && s.success)
    }
}

/// The arm side's drivers, shared by experts and policies in-process.
pub struct ArmSide {
    pub driver: ArmDriver,
    pub joints: JointDriver,
}

impl ArmSide {
    pub fn new(config: &FalconConfig, world: &SimWorld) -> anyhow::Result<Self> {
        let mut driver = ArmDriver::new(config.limits.arm.clone());
        driver.observe(&world.arm_state(0, 0));
        let joints = JointDriver::new(ArmKinematics::embedded()?, world.arm_joints());
        Ok(Self { driver, joints })
    }

    pub fn set_goal(&mut self, target: &ArmTarget) {
        self.driver.set_goal(ArmAction { pose: target.pose, gripper: target.gripper }, target.source);
    }

    /// One 100 Hz driver tick: interpolate, solve IK, command the world's arm.
    pub fn drive(&mut self, world: &mut SimWorld) {
        self.drive_traced(world, 0);
    }

    /// [`drive`](Self::drive), returning this tick's set-point and joint command (stamped `stamp_ns`).
    pub fn drive_traced(&mut self, world: &mut SimWorld, stamp_ns: u64) -> Option<(ArmTarget, ArmJointCommand)> {
        let setpoint = self.driver.step(SafetyState::Running, DT, stamp_ns)?;
        let cmd = self.joints.step(&setpoint);
        world.command_arm(cmd.positions, cmd.gripper);
        Some((setpoint, cmd))
    }
}

/// What a per-step observer of [`run_experts_observed`] sees on each 100 Hz tick: the world as sensors see it
/// at `stamp_ns` (before the step) and what the controllers sent on this tick.
pub struct Tick<'a> {
    pub world: &'a SimWorld,
    /// Simulated time of this tick, nanoseconds (`world.steps` x 10 ms).
    pub stamp_ns: u64,
    /// The base expert's `a_quad`, on the ticks it acted (50 Hz).
    pub base_cmd: Option<[f32; 5]>,
    /// The arm expert's end-effector goal, on the ticks it set one (10 Hz).
    pub arm_goal: Option<&'a ArmTarget>,
    /// The arm driver's interpolated set-point (100 Hz).
    pub arm_setpoint: Option<&'a ArmTarget>,
    /// The joint command IK made of the set-point (100 Hz).
    pub arm_joint_cmd: Option<&'a ArmJointCommand>,
}

/// A per-tick observer of [`run_experts_observed`].
pub type Observer<'o> = &'o mut dyn FnMut(&Tick) -> anyhow::Result<()>;

/// Simulated time of world step `steps`, nanoseconds.
pub fn step_ns(steps: u64) -> u64 {
    steps * (DT as f64 * 1e9).round() as u64
}

/// Runs one episode with the scripted experts on both sides.
pub fn run_experts(spec: &EpisodeSpec, config: &FalconConfig) -> anyhow::Result<EpisodeReport> {
    run_experts_observed(spec, config, None)
}

/// [`run_experts`] with an optional observer called on every tick (recording, trajectories); an observer's
/// error ends the episode with that error. The observer cannot change the episode: with or without one, the
/// same spec gives the same report.
pub fn run_experts_observed(
    spec: &EpisodeSpec,
    config: &FalconConfig,
    observer: Option<Observer>,
) -> anyhow::Result<EpisodeReport> {
    run_with_operators(spec, config, Operators::default(), observer)
}

/// Which sides a simulated human drives (the expert's commands through an operator profile), for the
/// mixed-autonomy experiments; `None` leaves the side to the scripted expert.
#[derive(Debug, Clone, Copy, Default)]
pub struct Operators {
    pub base: Option<OperatorProfile>,
    pub arm: Option<OperatorProfile>,
    /// Perturbed execution of the base side (DART); observers still see the expert's clean command.
    pub base_perturbation: Option<BasePerturbation>,
    /// Perturbed execution of the arm side's end-effector targets (DART); observers still see the expert's
    /// clean target.
    pub arm_perturbation: Option<ArmPerturbation>,
    /// The base expert parks at a pose drawn per episode within this spread (m; 0: always at `PARK`).
    pub park_spread: f32,
    /// The arm expert pauses up to this long before each manipulation stage, drawn per episode and stage
    /// (s; 0: no pause). See [`crate::experts::arm::Hesitation`].
    pub arm_hesitation_s: f32,
    /// Which revision of the arm expert's pick and place plans runs.
    pub arm_plan: crate::experts::arm::ArmPlan,
}

/// [`run_experts_observed`] with simulated operators on the chosen sides.
pub fn run_with_operators(
    spec: &EpisodeSpec,
    config: &FalconConfig,
    operators: Operators,
    mut observer: Option<Observer>,
) -> anyhow::Result<EpisodeReport> {
    let mut world = SimWorld::from_config(spec, config)?;
    let mut base_operator = operators.base.map(|p| Operator::<5>::new(p, spec.seed ^ 0xBA5E));
    let mut arm_operator = operators.arm.map(|p| Operator::<8>::new(p, spec.seed ^ 0xA2A));
    let mut perturber = operators.base_perturbation.map(|p| Perturber::new(p, spec.seed));
    let mut arm_perturber = operators.arm_perturbation.map(|p| ArmPerturber::new(p, spec.seed));
    let mut executed = [0.0, 0.0, 0.0, 0.0, 0.30];
    let mut base = BaseExpert::parking_at(crate::experts::base::park_for(spec.seed, operators.park_spread)?);
    let arm = if operators.arm_hesitation_s > 0.0 {
        ArmExpert::hesitating(crate::experts::arm::Hesitation { max_s: operators.arm_hesitation_s, seed: spec.seed })
    } else {
        ArmExpert::new()
    };
    let mut arm = arm.with_plan(operators.arm_plan);
    let mut arm_side = ArmSide::new(config, &world)?;
    while !world.done() {
        let stamp_ns = step_ns(world.steps);
        let mut base_cmd = None;
        if world.steps % BASE_EVERY == 0 {
            let expert = base.act(&world);
            let a_quad = match base_operator.as_mut() {
                Some(op) => {
                    op.filter(world.time_s, expert, DT * BASE_EVERY as f32).unwrap_or([0.0, 0.0, 0.0, 0.0, 0.30])
                }
                None => expert,
            };
            base_cmd = Some(a_quad);
            let navigating = world.stage() == Some(crate::stages::Stage::Navigation);
            executed = match perturber.as_mut() {
                Some(p) => p.perturb(a_quad, DT * BASE_EVERY as f32, navigating),
                None => a_quad,
            };
        }
        let mut arm_goal = None;
        if world.steps % POLICY_EVERY == 0 {
            let expert = arm.act(&world);
            let operated = match (arm_operator.as_mut(), expert) {
                (Some(op), Some(t)) => {
                    op.filter(world.time_s, target_channels(&t), DT * POLICY_EVERY as f32).map(|c| with_channels(&t, c))
                }
                (Some(_), None) => None,
                (None, t) => t,
            };
            if let Some(mut target) = operated {
                target.stamp_ns = stamp_ns;
                let mut executed = target;
                if let Some(p) = arm_perturber.as_mut() {
                    executed.pose.position = p.perturb(target.pose.position, DT * POLICY_EVERY as f32);
                }
                arm_side.set_goal(&executed);
                arm_goal = Some(target);
            }
        }
        let driven = arm_side.drive_traced(&mut world, stamp_ns);
        if let Some(observe) = observer.as_mut() {
            observe(&Tick {
                world: &world,
                stamp_ns,
                base_cmd,
                arm_goal: arm_goal.as_ref(),
                arm_setpoint: driven.as_ref().map(|d| &d.0),
                arm_joint_cmd: driven.as_ref().map(|d| &d.1),
            })?;
        }
        world.step(executed);
    }
    Ok(report(&world, arm_side.joints.ik_failures))
}

/// An end-effector target as operator channels: position, quaternion, gripper.
pub fn target_channels(t: &ArmTarget) -> [f32; 8] {
    let [x, y, z] = t.pose.position;
    let [qx, qy, qz, qw] = t.pose.orientation;
    [x, y, z, qx, qy, qz, qw, t.gripper]
}

fn with_channels(t: &ArmTarget, c: [f32; 8]) -> ArmTarget {
    let n = (c[3] * c[3] + c[4] * c[4] + c[5] * c[5] + c[6] * c[6]).sqrt().max(1e-6);
    let mut out = *t;
    out.pose.position = [c[0], c[1], c[2]];
    out.pose.orientation = [c[3] / n, c[4] / n, c[5] / n, c[6] / n];
    out.gripper = c[7];
    out
}

pub fn report(world: &SimWorld, ik_failures: u64) -> EpisodeReport {
    let outcome =
        world.outcome.clone().unwrap_or(crate::sim::Outcome { success: false, reason: "not finished".into() });
    EpisodeReport {
        task: world.task.id.clone(),
        region: world.spec_region.clone(),
        seed: world.seed,
        success: outcome.success,
        reason: outcome.reason,
        stages: world.stage_results.clone(),
        duration_s: world.time_s,
        ik_failures,
        tcp_at_end: world.ee_to_world().translation.vector.into(),
        toy_at_end: world.toy.position.coords.into(),
    }
}
