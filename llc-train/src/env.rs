//! One locomotion environment: the legged simulation driven by the deployed controller
//! ([`falcon_llc::LlcController`]: the same observation, clipping, joint-limit clamps, 50/200 Hz interpolation
//! and fall detection as on the robot). PPO's action for a step is handed to the controller through
//! [`HandedAction`], so what is trained is exactly what runs.

use std::sync::{Arc, Mutex};

use falcon_common::config::LlcSection;
use falcon_common::msg::{BaseCommand, CommandSource, LEG_JOINTS};
use falcon_legged::{LegState, LeggedModel, LeggedSim, PdTargets, Randomization};
use falcon_llc::{LlcController, LocomotionPolicy, Mode};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};

use crate::commands::CommandRanges;
use crate::reward::{RewardTerms, RewardWeights, StepMeasures};

/// Values the critic reads beyond the actor's observation (privileged, simulation only): trunk linear velocity
/// (3), height, foot contacts (4), friction, payload scale, motor strength.
pub const CRITIC_EXTRA: usize = 11;

/// The environment's settings (`falcon train-llc --config`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EnvConfig {
    pub episode_s: f32,
    pub commands: CommandRanges,
    pub randomization: Randomization,
    pub rewards: RewardWeights,
    /// A trunk below this height is a fall, metres.
    pub min_height: f32,
    /// Trunk height at a reset, metres, and the spread of the joint angles around standing, radians.
    pub start_height: f32,
    pub start_joint_noise: f32,
}

impl Default for EnvConfig {
    fn default() -> Self {
        Self {
            episode_s: 20.0,
            commands: CommandRanges::default(),
            randomization: Randomization::default(),
            rewards: RewardWeights::default(),
            min_height: 0.12,
            start_height: 0.30,
            start_joint_noise: 0.05,
        }
    }
}

impl EnvConfig {
    pub fn validate(&self) -> anyhow::Result<()> {
        anyhow::ensure!(self.episode_s > 0.0, "`episode_s` must be positive");
        anyhow::ensure!(
            self.min_height >= 0.0 && self.start_height > self.min_height,
            "`start_height` must exceed `min_height`"
        );
        anyhow::ensure!(self.start_joint_noise >= 0.0, "`start_joint_noise` must be non-negative");
        self.commands.validate()?;
        self.randomization.validate()
    }
}

#[derive(Default)]
struct Handoff {
    action: [f32; LEG_JOINTS],
    seen_obs: Vec<f32>,
    calls: u64,
}

/// The policy the controller runs during training: it answers with the action PPO chose for this step and
/// keeps the observation the controller built, which must equal the one PPO chose from.
pub struct HandedAction(Arc<Mutex<Handoff>>);

impl LocomotionPolicy for HandedAction {
    fn name(&self) -> String {
        "ppo rollout".into()
    }

    fn uses_last_action(&self) -> bool {
        true
    }

    fn act(&mut self, obs: &[f32]) -> anyhow::Result<[f32; LEG_JOINTS]> {
        let mut h = self.0.lock().map_err(|_| anyhow::anyhow!("handoff poisoned"))?;
        h.seen_obs.clear();
        h.seen_obs.extend_from_slice(obs);
        h.calls += 1;
        Ok(h.action)
    }
}

/// What one step did.
#[derive(Debug, Clone, Copy)]
pub struct StepOut {
    pub reward: f32,
    /// The episode ended in a fall (a true terminal state).
    pub fell: bool,
    /// The episode reached its time limit (bootstrap from the value).
    pub truncated: bool,
    pub terms: RewardTerms,
    /// Squared velocity tracking errors this step: `(vx, vy)` and `wz`.
    pub lin_err_sq: f32,
    pub ang_err_sq: f32,
    /// `(return, steps)` of the episode that ended with this step.
    pub finished: Option<(f32, u32)>,
}

pub struct LocomotionEnv {
    config: EnvConfig,
    llc: LlcSection,
    model: LeggedModel,
    standing: [f32; LEG_JOINTS],
    limits: [[f32; 2]; LEG_JOINTS],
    efforts: [f32; LEG_JOINTS],
    sim: LeggedSim,
    controller: LlcController,
    handoff: Arc<Mutex<Handoff>>,
    rng: StdRng,
    command: [f32; 5],
    last_action: [f32; LEG_JOINTS],
    air_time: [f32; 4],
    contact: [bool; 4],
    steps: u32,
    episode_return: f32,
    episodes: u64,
    state: LegState,
}

impl LocomotionEnv {
    /// `seed` fixes this environment's episodes (randomisation, starts, commands).
    pub fn new(
        config: EnvConfig,
        llc: LlcSection,
        robot: &falcon_robot::RobotModel,
        seed: u64,
    ) -> anyhow::Result<Self> {
        config.validate()?;
        let model = LeggedModel::embedded()?;
        let standing = llc.default_joint_offsets.unwrap_or_else(|| robot.standing_legs());
        let limits = robot.leg_joint_limits();
        let efforts = std::array::from_fn(|i| model.joints[i].effort);
        let handoff = Arc::new(Mutex::new(Handoff::default()));
        let controller = LlcController::new(
            llc.clone(),
            standing,
            limits,
            config.commands.height[0].max(0.2),
            Box::new(HandedAction(handoff.clone())),
        );
        let sim =
            LeggedSim::new(model.clone(), Isometry3::identity(), standing, falcon_legged::EpisodeParams::nominal());
        let state = sim.state();
        let mut env = Self {
            config,
            llc,
            model,
            standing,
            limits,
            efforts,
            sim,
            controller,
            handoff,
            rng: StdRng::seed_from_u64(seed),
            command: [0.0; 5],
            last_action: [0.0; LEG_JOINTS],
            air_time: [0.0; 4],
            contact: [true; 4],
            steps: 0,
            episode_return: 0.0,
            episodes: 0,
            state,
        };
        env.reset();
        Ok(env)
    }

    /// Policy steps per second.
    pub fn policy_hz(&self) -> f32 {
        self.llc.policy_hz as f32
    }

    pub fn obs_dim(&self) -> usize {
        falcon_llc::OBS_DIM + LEG_JOINTS
    }

    pub fn critic_dim(&self) -> usize {
        self.obs_dim() + CRITIC_EXTRA
    }

    pub fn command(&self) -> [f32; 5] {
        self.command
    }

    /// Asks for a command from now on (evaluation; training draws its own).
    pub fn set_command(&mut self, command: [f32; 5]) {
        self.command = command;
    }

    pub fn state(&self) -> &LegState {
        &self.state
    }

    /// A new episode: a randomised robot standing near its default pose, a new command.
    pub fn reset(&mut self) {
        let episode_seed = self.rng.random::<u64>();
        let params = self.config.randomization.sample(episode_seed);
        let noise = self.config.start_joint_noise;
        let q: [f32; LEG_JOINTS] = std::array::from_fn(|i| {
            let [lo, hi] = self.limits[i];
            let dq = if noise > 0.0 { self.rng.random_range(-noise..=noise) } else { 0.0 };
            (self.standing[i] + dq).clamp(lo, hi)
        });
        let yaw = self.rng.random_range(-std::f32::consts::PI..std::f32::consts::PI);
        let trunk = Isometry3::from_parts(
            Translation3::new(0.0, 0.0, self.config.start_height),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw),
        );
        self.sim = LeggedSim::new(self.model.clone(), trunk, q, params);
        self.controller.reset();
        self.command = self.config.commands.sample(&mut self.rng);
        self.last_action = [0.0; LEG_JOINTS];
        self.air_time = [0.0; 4];
        self.state = self.sim.state();
        self.contact = self.state.foot_contact;
        self.steps = 0;
        self.episode_return = 0.0;
        self.episodes += 1;
    }

    fn base_command(&self) -> BaseCommand {
        let stamp_ns = (self.sim.time_s as f64 * 1e9) as u64;
        BaseCommand::from_array(self.steps as u64, stamp_ns, CommandSource::Policy, self.command)
    }

    /// The actor's observation now: `s_LLC` and the previous action, as the controller builds it.
    pub fn observe(&self, out: &mut Vec<f32>) {
        let state = self.state.to_base_state(0, 0);
        out.extend_from_slice(&falcon_llc::observation(&state, &self.base_command()));
        out.extend_from_slice(&self.last_action);
    }

    /// The critic's observation: the actor's and the privileged values.
    pub fn observe_critic(&self, out: &mut Vec<f32>) {
        self.observe(out);
        self.observe_privileged(out);
    }

    /// The [`CRITIC_EXTRA`] values the critic reads after the actor's observation.
    pub fn observe_privileged(&self, out: &mut Vec<f32>) {
        let s = &self.state;
        let p = self.sim.params();
        out.extend_from_slice(s.linear_velocity.as_slice());
        out.push(s.position.z);
        out.extend(s.foot_contact.map(|c| c as u8 as f32));
        out.extend([p.friction, p.payload_scale, p.motor_strength]);
    }

    /// One policy step with `action` (before clipping): the controller's joint cycles, the reward, and a
    /// reset when the episode ended.
    pub fn step(&mut self, action: &[f32; LEG_JOINTS]) -> anyhow::Result<StepOut> {
        let mut expected = Vec::with_capacity(self.obs_dim());
        self.observe(&mut expected);
        {
            let mut h = self.handoff.lock().map_err(|_| anyhow::anyhow!("handoff poisoned"))?;
            h.action = *action;
        }
        let before = self.state;
        let now_ns = |sim: &LeggedSim| (sim.time_s as f64 * 1e9) as u64;
        self.controller.set_command(self.base_command(), now_ns(&self.sim));
        let substeps = self.llc.substeps().max(1);
        let dt = falcon_legged::sim::DT;
        let (mut torque_sq, mut landed) = (0.0f32, [0.0f32; 4]);
        let strength = self.sim.params().motor_strength;
        let calls_before = self.handoff.lock().map(|h| h.calls).unwrap_or(0);
        for _ in 0..substeps {
            let base_state = self.state.to_base_state(0, now_ns(&self.sim));
            let cmd = self.controller.tick(&base_state, now_ns(&self.sim));
            for i in 0..LEG_JOINTS {
                let tau =
                    cmd.kp * strength * (cmd.positions[i] - self.state.q[i]) - cmd.kd * strength * self.state.qd[i];
                let limit = self.efforts[i] * strength;
                torque_sq += tau.clamp(-limit, limit).powi(2) / substeps as f32;
            }
            self.sim.step(PdTargets { q: cmd.positions, kp: cmd.kp, kd: cmd.kd });
            self.state = self.sim.state();
            let feet = landed.iter_mut().zip(self.air_time.iter_mut()).zip(self.contact.iter_mut());
            for (((landed, air), contact), &touching) in feet.zip(&self.state.foot_contact) {
                if touching && !*contact {
                    *landed = landed.max(*air);
                }
                *air = if touching { 0.0 } else { *air + dt };
                *contact = touching;
            }
        }
        {
            let h = self.handoff.lock().map_err(|_| anyhow::anyhow!("handoff poisoned"))?;
            anyhow::ensure!(
                h.calls == calls_before + 1 || matches!(self.controller.mode(), Mode::Damping { .. }),
                "the controller ran its policy {} times in one policy step",
                h.calls - calls_before
            );
            if h.calls == calls_before + 1 {
                anyhow::ensure!(h.seen_obs == expected, "the controller's observation differs from the trainer's");
            }
        }
        let clip = self.llc.action_clip;
        let clipped = action.map(|a| a.clamp(-clip, clip));
        let policy_dt = substeps as f32 * dt;
        let s = &self.state;
        let fell = matches!(self.controller.mode(), Mode::Damping { .. })
            || s.trunk_contact
            || s.position.z < self.config.min_height;
        let joint_acc_sq = (0..LEG_JOINTS).map(|i| ((s.qd[i] - before.qd[i]) / policy_dt).powi(2)).sum();
        let measures = StepMeasures {
            command: self.command,
            linear_velocity: s.linear_velocity.into(),
            angular_velocity: s.angular_velocity.into(),
            projected_gravity: s.projected_gravity.into(),
            height: s.position.z,
            q: s.q,
            limits: self.limits,
            torque_sq,
            joint_acc_sq,
            action: clipped,
            last_action: self.last_action,
            landed_air_time: landed,
            leg_contacts: s.leg_contacts,
            fell,
        };
        let terms = RewardTerms::measure(&measures, &self.config.rewards);
        let reward = terms.total(&self.config.rewards, policy_dt, fell);
        let lin_err_sq =
            (self.command[0] - s.linear_velocity.x).powi(2) + (self.command[1] - s.linear_velocity.y).powi(2);
        let ang_err_sq = (self.command[2] - s.angular_velocity.z).powi(2);
        self.last_action = clipped;
        self.steps += 1;
        self.episode_return += reward;
        let resample = (self.config.commands.resample_s * self.policy_hz()).round().max(1.0) as u32;
        if self.steps.is_multiple_of(resample) {
            self.command = self.config.commands.sample(&mut self.rng);
        }
        let truncated = !fell && self.steps as f32 >= self.config.episode_s * self.policy_hz();
        let finished = (fell || truncated).then_some((self.episode_return, self.steps));
        if fell || truncated {
            self.reset();
        }
        Ok(StepOut { reward, fell, truncated, terms, lin_err_sq, ang_err_sq, finished })
    }
}
