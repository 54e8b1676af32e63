//! The legged base (`sim.base = "legged"`): `a_quad` goes to the learned low-level controller, exactly as on the
//! robot, and the controller's 200 Hz joint targets drive the legged simulation (rapier3d, 12 PD joints on flat
//! ground). The trunk pose the arm rides on, the velocities and the leg joints all come from that physics;
//! a fall (the controller in damping mode, or the trunk on the ground) ends the episode. The world's
//! [`BasePose`] has no roll: the arm and cameras ride on the trunk's position, yaw and pitch.

use rand::rngs::StdRng;

use falcon_common::config::{BaseLimits, FalconConfig};
use falcon_common::msg::{BaseCommand, CommandSource, LEG_JOINTS};
use falcon_legged::{EpisodeParams, LegState, LeggedModel, LeggedSim, PdTargets};
use falcon_llc::{LlcController, Mode};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

use crate::base::{BaseDynamics, BasePose, BaseTwist};

pub struct LeggedBase {
    model: LeggedModel,
    controller: LlcController,
    standing: [f32; LEG_JOINTS],
    limits: BaseLimits,
    sim: LeggedSim,
    state: LegState,
    /// Simulated time not yet stepped by the legged simulation (its step is half the world's).
    debt_s: f32,
    seq: u64,
}

impl LeggedBase {
    /// The controller checkpoint `llc.policy` loaded as the base agent loads it (settings checked).
    pub fn from_config(config: &FalconConfig, robot: &falcon_robot::RobotModel) -> anyhow::Result<Self> {
        let dir = config.llc.policy.as_ref().ok_or_else(|| {
            anyhow::anyhow!("sim.base = \"legged\" needs a controller checkpoint in llc.policy (falcon train-llc)")
        })?;
        let controller = falcon_llc::load_controller(config, robot, dir)?;
        let standing = falcon_llc::joint_offsets(config, robot);
        Self::new(controller, standing, config.limits.base.clone())
    }

    pub fn new(controller: LlcController, standing: [f32; LEG_JOINTS], limits: BaseLimits) -> anyhow::Result<Self> {
        let model = LeggedModel::embedded()?;
        let sim = LeggedSim::new(model.clone(), Isometry3::identity(), standing, EpisodeParams::nominal());
        let state = sim.state();
        Ok(Self { model, controller, standing, limits, sim, state, debt_s: 0.0, seq: 0 })
    }

    fn now_ns(&self) -> u64 {
        (self.sim.time_s as f64 * 1e9) as u64
    }
}

impl BaseDynamics for LeggedBase {
    fn reset(&mut self, pose: BasePose, _rng: &mut StdRng) {
        let trunk = Isometry3::from_parts(
            Translation3::new(pose.x, pose.y, pose.height),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), pose.yaw),
        );
        self.sim = LeggedSim::new(self.model.clone(), trunk, self.standing, EpisodeParams::nominal());
        self.state = self.sim.state();
        self.controller.reset();
        self.debt_s = 0.0;
    }

    fn step(&mut self, command: [f32; 5], dt: f32, _rng: &mut StdRng) {
        let l = &self.limits;
        let ranges = [l.vx, l.vy, l.wz, l.pitch, l.height];
        let command: [f32; 5] = std::array::from_fn(|i| command[i].clamp(ranges[i][0], ranges[i][1]));
        self.seq += 1;
        let now = self.now_ns();
        self.controller.set_command(BaseCommand::from_array(self.seq, now, CommandSource::Policy, command), now);
        self.debt_s += dt;
        // Whole legged steps only; the remainder waits for the next world step (10 ms = two 5 ms steps).
        while self.debt_s >= falcon_legged::DT * 0.999 {
            let now = self.now_ns();
            let cmd = self.controller.tick(&self.state.to_base_state(0, now), now);
            self.sim.step(PdTargets { q: cmd.positions, kp: cmd.kp, kd: cmd.kd });
            self.state = self.sim.state();
            self.debt_s -= falcon_legged::DT;
        }
    }

    fn pose(&self) -> BasePose {
        let s = &self.state;
        let (_, pitch, yaw) = s.orientation.euler_angles();
        BasePose { x: s.position.x, y: s.position.y, yaw, pitch, height: s.position.z }
    }

    fn twist(&self) -> BaseTwist {
        let s = &self.state;
        BaseTwist { vx: s.linear_velocity.x, vy: s.linear_velocity.y, wz: s.angular_velocity.z }
    }

    fn angular_velocity(&self) -> [f32; 3] {
        self.state.angular_velocity.into()
    }

    fn legs(&self) -> ([f32; 12], [f32; 12]) {
        (self.state.q, self.state.qd)
    }

    fn fault(&self) -> Option<String> {
        let tilt = falcon_llc::controller::tilt_deg(&self.state.projected_gravity.into());
        if let Mode::Damping { .. } = self.controller.mode() {
            return Some(format!("the legged base fell: the controller is in damping mode (tilt {tilt:.0} deg)"));
        }
        self.state
            .trunk_contact
            .then(|| format!("the legged base fell: its trunk is on the ground (tilt {tilt:.0} deg)"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use falcon_common::config::LlcSection;
    use falcon_llc::LocomotionPolicy;
    use rand::SeedableRng;

    /// A test double: the controller's policy answering with one fixed action.
    struct Constant([f32; LEG_JOINTS]);

    impl LocomotionPolicy for Constant {
        fn name(&self) -> String {
            "constant".into()
        }
        fn uses_last_action(&self) -> bool {
            false
        }
        fn act(&mut self, _obs: &[f32]) -> anyhow::Result<[f32; LEG_JOINTS]> {
            Ok(self.0)
        }
    }

    fn base(llc: LlcSection, action: f32) -> LeggedBase {
        let robot = falcon_robot::RobotModel::embedded().unwrap();
        let standing = robot.standing_legs();
        let controller =
            LlcController::new(llc, standing, robot.leg_joint_limits(), 0.28, Box::new(Constant([action; 12])));
        LeggedBase::new(controller, standing, BaseLimits::default()).unwrap()
    }

    #[test]
    fn the_standing_controller_holds_the_trunk_where_the_episode_put_it() {
        let mut b = base(LlcSection::default(), 0.0);
        let mut rng = StdRng::seed_from_u64(0);
        let start = BasePose { x: 0.5, y: -0.2, yaw: 0.4, pitch: 0.0, height: 0.30 };
        b.reset(start, &mut rng);
        for _ in 0..200 {
            b.step([0.0, 0.0, 0.0, 0.0, 0.28], 0.01, &mut rng);
        }
        let p = b.pose();
        assert!(b.fault().is_none(), "{:?}", b.fault());
        assert!((p.x - start.x).abs() < 0.05 && (p.y - start.y).abs() < 0.05, "drifted to {p:?}");
        assert!((p.yaw - start.yaw).abs() < 0.1 && p.pitch.abs() < 0.15, "{p:?}");
        assert!((0.18..0.36).contains(&p.height), "trunk at {p:?}");
        assert_eq!(b.sim.steps, 400, "two 5 ms legged steps per 10 ms world step");
    }

    #[test]
    fn legs_without_stiffness_fall_and_say_so() {
        let llc = LlcSection { kp: 0.0, kd: 0.0, ..Default::default() };
        let mut b = base(llc, 0.0);
        let mut rng = StdRng::seed_from_u64(0);
        b.reset(BasePose { height: 0.30, ..Default::default() }, &mut rng);
        let mut fault = None;
        for _ in 0..300 {
            b.step([0.0, 0.0, 0.0, 0.0, 0.28], 0.01, &mut rng);
            fault = fault.or(b.fault());
        }
        let fault = fault.expect("a robot with limp legs falls within 3 s");
        assert!(fault.contains("the legged base fell"), "{fault}");
    }
}
