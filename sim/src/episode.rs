//! In-process episodes: the world stepped without Zenoh, for fast evaluation and demonstration collection.
//! The arm side goes through the same driver path as the arm agent: end-effector targets -> [`ArmDriver`]
//! (workspace clamp, 100 Hz interpolation) -> [`JointDriver`] (IK) -> joint targets.

use falcon_agent_arm::driver::ArmDriver;
use falcon_agent_arm::joint_driver::JointDriver;
use falcon_agent_arm::kinematics::ArmKinematics;
use falcon_agent_arm::ArmAction;
use falcon_common::config::FalconConfig;
use falcon_common::msg::{ArmTarget, StageResult};
use falcon_common::safety::SafetyState;

use crate::experts::{ArmExpert, BaseExpert};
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
    pub fn reached(&self, stage: &str) -> bool {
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
        if let Some(setpoint) = self.driver.step(SafetyState::Running, DT, 0) {
            let cmd = self.joints.step(&setpoint);
            world.command_arm(cmd.positions, cmd.gripper);
        }
    }
}

/// Runs one episode with the scripted experts on both sides.
pub fn run_experts(spec: &EpisodeSpec, config: &FalconConfig) -> anyhow::Result<EpisodeReport> {
    let mut world = SimWorld::new(spec, config.limits.base.clone())?;
    let mut base = BaseExpert::new();
    let mut arm = ArmExpert::new();
    let mut arm_side = ArmSide::new(config, &world)?;
    let mut a_quad = [0.0, 0.0, 0.0, 0.0, 0.30];
    while !world.done() {
        if world.steps % BASE_EVERY == 0 {
            a_quad = base.act(&world);
        }
        if world.steps % POLICY_EVERY == 0 {
            if let Some(target) = arm.act(&world) {
                arm_side.set_goal(&target);
            }
        }
        arm_side.drive(&mut world);
        world.step(a_quad);
    }
    Ok(report(&world, arm_side.joints.ik_failures))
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::task::TaskDef;

    #[test]
    #[ignore = "diagnostic: prints one expert episode per task"]
    fn one_expert_episode_each() {
        falcon_common::cli::init_logging("error");
        let config = FalconConfig::default();
        for task in ["t1", "t2"] {
            for seed in 0..3 {
                let spec = EpisodeSpec { task: TaskDef::load(task).unwrap(), region: "center".into(), seed };
                let r = run_experts(&spec, &config).unwrap();
                eprintln!(
                    "{task} seed {seed}: {} {} in {:.1}s ik_fail {} tcp {:?} toy {:?}",
                    r.success, r.reason, r.duration_s, r.ik_failures, r.tcp_at_end, r.toy_at_end
                );
            }
        }
    }
}

#[cfg(test)]
mod diag {
    use super::*;
    use crate::task::TaskDef;
    use falcon_agent_arm::kinematics::iso_to_pose;

    #[test]
    #[ignore = "diagnostic"]
    fn reachability_of_key_targets() {
        let config = FalconConfig::default();
        let spec = EpisodeSpec { task: TaskDef::load("t1").unwrap(), region: "center".into(), seed: 0 };
        let mut w = SimWorld::new(&spec, config.limits.base.clone()).unwrap();
        // Park the base.
        let mut b = BaseExpert::new();
        while w.stage() == Some(crate::stages::Stage::Navigation) {
            let a = b.act(&w);
            w.step(a);
        }
        let ab = w.arm_base_to_world();
        eprintln!(
            "base {:?} arm_base {:?} ee {:?}",
            w.base_pose(),
            ab.translation.vector,
            w.ee_to_world().translation.vector
        );
        let k = w.kinematics();
        let h = w.cabinet.top().handle();
        for (name, rot) in [
            ("handle grip", nalgebra::UnitQuaternion::from_axis_angle(&nalgebra::Vector3::x_axis(), 1.5708)),
            ("forward", nalgebra::UnitQuaternion::identity()),
        ] {
            for dx in [-0.18f32, -0.20, -0.22, -0.24] {
                let t = crate::geom::Iso::from_parts(nalgebra::Translation3::new(h.x + dx, h.y, h.z), rot);
                let rel = ab.inverse() * t;
                let r = k.ik(&iso_to_pose(&rel), &w.arm_joints());
                eprintln!(
                    "{name} dx {dx}: rel {:?} -> {:?}",
                    rel.translation.vector,
                    r.map(|q| q.map(|v| (v * 100.0).round() / 100.0))
                );
            }
        }
        let t = &w.toy.position;
        for deg in [0.0f32, 20.0, 30.0, 45.0] {
            for dz in [0.0f32, 0.04] {
                let rot = nalgebra::UnitQuaternion::from_axis_angle(&nalgebra::Vector3::y_axis(), deg.to_radians());
                let tt = crate::geom::Iso::from_parts(nalgebra::Translation3::new(t.x, t.y, t.z - dz), rot);
                let rel = ab.inverse() * tt;
                let r = k.ik(&iso_to_pose(&rel), &w.arm_joints());
                eprintln!("toy pitch {deg} body+{dz}: rel {:?} -> {:?}", rel.translation.vector, r.is_ok());
            }
        }
    }
}
