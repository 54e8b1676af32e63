//! One episode on the simulator, each side driven by its policy through the deployed agent runtime — the same
//! [`SideControl`] (policy runner, action queue, stop reasons, safety monitor) and the same side drivers
//! (clamps, interpolation, IK) as `falcon-agent-arm` / `falcon-agent-base` — on the simulator's clock, at the
//! config's rates. To isolate one side, the other can be the scripted expert (through its side's driver too).

use falcon_agent::cli::SidePolicy;
use falcon_agent::{Control, Inference, Perception, Received, Side, SideControl, SideDriver};
use falcon_agent_arm::ArmSide;
use falcon_agent_base::BaseSide;
use falcon_common::config::{FalconConfig, SafetyConfig};
use falcon_common::msg::{
    ArmJointCommand, ArmState, ArmTarget, BaseCommand, BaseState, Camera, CameraFrame, CommandSource, ControlHolder,
    Latent,
};
use falcon_common::safety::SafetyState;
use falcon_common::WireMessage;
use falcon_coordinator::{CoordinatorObservation, LatentEncoder};
use falcon_robot::ArmAction;
use falcon_sim::bridge::{due, CLOCK_START_NS, DT_NS, STATE_HZ};
use falcon_sim::collect::RigRenderer;
use falcon_sim::episode::{report, EpisodeReport};
use falcon_sim::experts::OperatorProfile;
use falcon_sim::experts::{ArmExpert, BaseExpert};
use falcon_sim::sim::{EpisodeSpec, SimWorld, DT};
use sha2::{Digest, Sha256};

use crate::operator::{OperatedSide, SimulatedOperator, TakeoverPlan, OPERATOR_EVERY};

/// Who drives a side.
pub enum SideBy<S: Side> {
    /// The scripted expert (privileged: it reads the world), for evaluating the other side alone.
    Expert,
    /// A policy, run by the agent runtime exactly as the agent program runs it.
    Policy(SidePolicy<S>),
    /// A simulated operator for the whole episode, in place of the side's program: the side runs under
    /// `--control teleop` and the operator's events go through its teleop mapping.
    Operator(OperatorProfile),
    /// A policy that a simulated operator takes over and hands back by the plan, through the side's take-over
    /// arbiter, as a person at `falcon teleop` does.
    TakenOver(SidePolicy<S>, TakeoverPlan),
}

/// One change of hands on a side during an episode (the side's `EpisodeControl::Handover`).
#[derive(Debug, Clone, PartialEq)]
pub struct HandoverSample {
    pub time_s: f32,
    pub side: &'static str,
    pub to: ControlHolder,
    pub reason: &'static str,
}

/// An episode's result and a digest of every command each side sent, per stream and in order: two runs that
/// command the robot identically have equal digests.
#[derive(Debug, Clone)]
pub struct EpisodeRun {
    pub report: EpisodeReport,
    pub commands: CommandDigests,
    /// The coordinator's phase belief and progress at each `z_t` (empty without a coordinator).
    pub phases: Vec<PhaseSample>,
    /// Where the robot was, at the policy rate (10 Hz of simulated time).
    pub trajectory: Vec<TrajectorySample>,
    /// Every take-over and hand-back, in order (empty without a taking-over operator).
    pub handovers: Vec<HandoverSample>,
    /// Driver ticks of each side with the operator holding it (base at its driver rate, arm at its own).
    pub operated_ticks: OperatedTicks,
}

/// How many driver ticks each side spent with an operator driving it (taken over, or under `--control teleop`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct OperatedTicks {
    pub base: u64,
    pub arm: u64,
}

impl OperatedTicks {
    pub fn add(&mut self, other: OperatedTicks) {
        self.base += other.base;
        self.arm += other.arm;
    }
}

/// The robot in the world frame at simulated time `time_s`: what a top-down trajectory plot and a failure
/// analysis need.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrajectorySample {
    pub time_s: f32,
    /// Trunk centre x, y (m) and yaw (rad).
    pub base: [f32; 3],
    /// Tool centre point x, y, z (m).
    pub tcp: [f32; 3],
    /// Gripper opening (m).
    pub gripper: f32,
    /// How far the top drawer is open (m).
    pub drawer: f32,
    /// Toy centre x, y, z (m): whether a pick missed and by how much.
    pub toy: [f32; 3],
}

impl TrajectorySample {
    pub const CSV_HEADER: &'static str =
        "time_s,base_x,base_y,base_yaw,tcp_x,tcp_y,tcp_z,gripper,drawer,toy_x,toy_y,toy_z";

    fn of(world: &SimWorld) -> Self {
        let b = world.base_pose();
        let tcp = world.ee_to_world().translation.vector;
        Self {
            time_s: world.time_s,
            base: [b.x, b.y, b.yaw],
            tcp: [tcp.x, tcp.y, tcp.z],
            gripper: world.gripper_opening(),
            drawer: world.cabinet.top().opening,
            toy: [world.toy.position.x, world.toy.position.y, world.toy.position.z],
        }
    }

    pub fn csv_row(&self) -> String {
        let [bx, by, yaw] = self.base;
        let [x, y, z] = self.tcp;
        let [tx, ty, tz] = self.toy;
        format!(
            "{:.2},{bx:.4},{by:.4},{yaw:.4},{x:.4},{y:.4},{z:.4},{:.4},{:.4},{tx:.4},{ty:.4},{tz:.4}",
            self.time_s, self.gripper, self.drawer
        )
    }
}

/// `rho_t` and `p_t` of one `z_t`, at simulated time `time_s`.
#[derive(Debug, Clone, PartialEq)]
pub struct PhaseSample {
    pub time_s: f32,
    pub rho: Vec<f32>,
    pub progress: f32,
    /// The phase the simulator measures from scene state (for comparison only; no program sees it).
    pub true_phase: Option<usize>,
}

/// One digest per command stream (the streams of the keys `base/cmd`, `arm/target`, `arm/joint_cmd`).
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct CommandDigests {
    pub base: StreamDigest,
    pub arm_target: StreamDigest,
    pub arm_joints: StreamDigest,
}

impl CommandDigests {
    pub fn count(&self) -> u64 {
        self.base.count + self.arm_target.count + self.arm_joints.count
    }
}

impl std::fmt::Display for CommandDigests {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "base/cmd {}, arm/target {}, arm/joint_cmd {}", self.base, self.arm_target, self.arm_joints)
    }
}

/// A command whose `seq` is its sender's own message counter: an agent that runs many episodes numbers on
/// where a fresh one starts at 1, so digests leave it out and compare what was commanded.
pub trait NumberedCommand: WireMessage + Clone {
    fn without_seq(&self) -> Self;
}

macro_rules! numbered {
    ($($t:ty),*) => {$(
        impl NumberedCommand for $t {
            fn without_seq(&self) -> Self {
                Self { seq: 0, ..self.clone() }
            }
        }
    )*};
}
numbered!(BaseCommand, ArmTarget, ArmJointCommand);

/// SHA-256 over the wire encoding of every message of one stream (its `seq` left out), in order, and their
/// count.
#[derive(Clone, Default)]
pub struct StreamDigest {
    hasher: Sha256,
    pub count: u64,
}

impl StreamDigest {
    pub fn add<M: NumberedCommand>(&mut self, message: &M) -> anyhow::Result<()> {
        self.hasher.update(falcon_common::encode(&message.without_seq())?);
        self.count += 1;
        Ok(())
    }

    pub fn hex(&self) -> String {
        hex::encode(self.hasher.clone().finalize())
    }
}

impl PartialEq for StreamDigest {
    fn eq(&self, other: &Self) -> bool {
        self.count == other.count && self.hex() == other.hex()
    }
}

impl Eq for StreamDigest {}

impl std::fmt::Debug for StreamDigest {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{self}")
    }
}

impl std::fmt::Display for StreamDigest {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{} messages, sha256 {}", self.count, &self.hex()[..16])
    }
}

/// World steps per driver tick of a side at `hz` (the 100 Hz world must divide into it).
fn steps_per_tick(hz: f64, field: &str) -> anyhow::Result<u64> {
    let steps = 1.0 / (hz * DT as f64);
    let rounded = steps.round();
    anyhow::ensure!(
        rounded >= 1.0 && (steps - rounded).abs() < 1e-6,
        "{field} = {hz} Hz is not a whole number of simulator steps of {} ms",
        DT * 1000.0
    );
    Ok(rounded as u64)
}

/// What the sides have received so far, as the simulator's Zenoh bridge delivers it in lockstep: states at
/// [`STATE_HZ`], cameras at their rates, each received while the side's clock still read the previous tick
/// (the bridge publishes a step's streams before that step's clock tick). Mirroring this makes an in-process
/// run command the robot exactly as the distributed lockstep run does.
#[derive(Default)]
struct Inbox {
    frames: Vec<(Camera, Received<CameraFrame>)>,
    arm: Option<Received<ArmState>>,
    base: Option<Received<BaseState>>,
    latent: Option<Received<Latent>>,
}

impl Inbox {
    /// Sensor streams on the episode's own steps, as `falcon-sim run` publishes them.
    fn deliver(&mut self, world: &SimWorld, rig: &mut RigRenderer, now: u64, received: u64) {
        if due(world.steps, STATE_HZ) {
            let seq = world.steps;
            self.arm = Some(Received { value: world.arm_state(seq, now), received_ns: received });
            self.base = Some(Received { value: world.base_state(seq, now), received_ns: received });
        }
        for f in rig.render_due(world, now) {
            self.frames.retain(|(c, _)| *c != f.camera);
            self.frames.push((f.camera, Received { value: f, received_ns: received }));
        }
    }

    fn perception<S: Clone>(&self, cameras: &[Camera], state: &Option<Received<S>>) -> Perception<S> {
        Perception {
            state: state.clone(),
            cameras: cameras
                .iter()
                .map(|c| (*c, self.frames.iter().find(|(l, _)| l == c).map(|(_, f)| f.clone())))
                .collect(),
            latent: self.latent.clone(),
            estop: false,
        }
    }
}

/// The coordinator in the loop: at its rate it encodes what it has received (the latest frame of every camera
/// and both states, as its Zenoh loop does) into `z_t`, which both sides receive like any other stream. It
/// encodes nothing while an input is missing or stale, as the deployed coordinator publishes nothing then.
struct CoordinatorPilot {
    encoder: Box<dyn LatentEncoder>,
    every: u64,
    seq: u64,
}

impl CoordinatorPilot {
    fn tick(&mut self, inbox: &Inbox, now: u64, safety: &SafetyConfig) -> anyhow::Result<Option<Latent>> {
        let received = |c: Camera| inbox.frames.iter().find(|(k, _)| *k == c).map(|(_, f)| f.received_ns);
        let cameras: Vec<(Camera, Option<u64>)> = Camera::ALL.iter().map(|c| (*c, received(*c))).collect();
        let (arm, base) = (inbox.arm.as_ref().map(|s| s.received_ns), inbox.base.as_ref().map(|s| s.received_ns));
        // The deployed coordinator's rule: nothing while an input is stale (in lockstep, the frames of the first
        // step count as received before the first clock tick).
        if !falcon_coordinator::coordinator::stale_inputs(now, &cameras, arm, base, safety).is_empty() {
            return Ok(None);
        }
        let frame = |c: Camera| inbox.frames.iter().find(|(k, _)| *k == c).map(|(_, f)| f.value.clone());
        let (Some(wrist), Some(body), Some(head), Some(arm), Some(base)) =
            (frame(Camera::Wrist), frame(Camera::Body), frame(Camera::Head), &inbox.arm, &inbox.base)
        else {
            return Ok(None);
        };
        let obs = CoordinatorObservation {
            stamp_ns: now,
            wrist,
            body,
            head,
            arm: arm.value.clone(),
            base: base.value.clone(),
        };
        let parts = self.encoder.encode(&obs)?;
        self.seq += 1;
        Ok(Some(Latent {
            seq: self.seq,
            stamp_ns: now,
            task_id: self.encoder.task_id(),
            model_hash: self.encoder.model_hash(),
            h: parts.h,
            rho: parts.rho,
            progress: parts.progress,
        }))
    }
}

/// One side in the loop: the runtime's control for a policy (perhaps with an operator who takes it over) or
/// for a teleoperated side, or the expert through the side's driver.
enum Pilot<S: Side> {
    Expert(S::Driver),
    Policy(SideControl<S>, Option<SimulatedOperator>),
    Operator(SideControl<S>, SimulatedOperator),
}

impl<S: OperatedSide> Pilot<S> {
    fn new(config: &FalconConfig, by: SideBy<S>, seed: u64) -> anyhow::Result<Self> {
        // Simulated time stands still while the policy thinks: chunks land in the tick that asked, or in the
        // next one as deployed (`clock.sim_inference`).
        let policy =
            |p| SideControl::new(config, Control::Policy(p), Inference::on_sim_clock(config.clock.sim_inference));
        Ok(match by {
            SideBy::Expert => Pilot::Expert(S::driver(config)?),
            SideBy::Policy(p) => Pilot::Policy(policy(p)?, None),
            SideBy::TakenOver(p, plan) => {
                Pilot::Policy(policy(p)?, Some(SimulatedOperator::taking_over::<S>(plan, seed)))
            }
            SideBy::Operator(profile) => Pilot::Operator(
                SideControl::new(config, Control::Teleop, Inference::InTick)?,
                SimulatedOperator::replacing::<S>(profile, seed),
            ),
        })
    }

    /// One driver tick of a runtime-driven side: the operator's message or events on operator ticks, then the
    /// side's own tick. A change of hands goes to `handovers`; `operated` counts the tick if an operator drove.
    fn tick(
        &mut self,
        world: &SimWorld,
        now: u64,
        perception: &Perception<S::State>,
        handovers: &mut Vec<HandoverSample>,
        operated: &mut u64,
    ) -> Option<S::Command> {
        let operator_tick = world.steps.is_multiple_of(OPERATOR_EVERY);
        let command = match self {
            Pilot::Expert(_) => unreachable!("the expert is driven by the loop"),
            Pilot::Policy(side, operator) => {
                if let Some(op) = operator.as_mut().filter(|_| operator_tick) {
                    let input = Received { value: op.input(world, now), received_ns: now };
                    if let Some(s) = side.offer_operator(now, true, vec![input]) {
                        handovers.push(HandoverSample {
                            time_s: world.time_s,
                            side: S::NAME,
                            to: s.to,
                            reason: s.reason,
                        });
                    }
                }
                side.tick(now, perception, &[]).command
            }
            Pilot::Operator(side, op) => {
                let events = if operator_tick { op.events(world) } else { Vec::new() };
                side.tick(now, perception, &events).command
            }
        };
        let by_operator = match self {
            Pilot::Expert(_) => false,
            Pilot::Policy(side, _) => side.holder() == ControlHolder::Operator,
            Pilot::Operator(..) => true,
        };
        *operated += u64::from(by_operator);
        command
    }
}

/// Runs one episode of `spec`; cameras render at their rates at `image_size`. Simulated time runs as in a
/// lockstep run of `falcon-sim run` (from [`CLOCK_START_NS`], one [`DT_NS`] per step), so the commands are the
/// ones the agent programs send over Zenoh for the same seed. With a `coordinator`, both sides receive its
/// `z_t` at `rates.latent_hz`; without one (the no-z_t pair), no side requires `z_t`, and a policy conditioned
/// on it holds, as the runtime never runs it without one.
pub fn run_episode(
    spec: &EpisodeSpec,
    config: &FalconConfig,
    image_size: u32,
    base: SideBy<BaseSide>,
    arm: SideBy<ArmSide>,
    coordinator: Option<Box<dyn LatentEncoder>>,
) -> anyhow::Result<EpisodeRun> {
    run_episode_from(spec, config, image_size, base, arm, coordinator, 0)
}

/// [`run_episode`] as the episode that begins at global step `first_step` of a multi-episode `falcon-sim run`
/// (whose clock counts steps over all episodes): the same stamps, camera schedule and policy ticks as the
/// agents see there after the episode's reset.
pub fn run_episode_from(
    spec: &EpisodeSpec,
    config: &FalconConfig,
    image_size: u32,
    base: SideBy<BaseSide>,
    arm: SideBy<ArmSide>,
    coordinator: Option<Box<dyn LatentEncoder>>,
    first_step: u64,
) -> anyhow::Result<EpisodeRun> {
    let mut config = config.clone();
    if coordinator.is_none() {
        config.safety.require_latent = false;
    }
    let config = &config;
    let mut coordinator = match coordinator {
        Some(encoder) => Some(CoordinatorPilot {
            encoder,
            every: steps_per_tick(config.rates.latent_hz, "rates.latent_hz")?,
            seq: 0,
        }),
        None => None,
    };
    let mut rho_trace = Vec::new();
    let mut trajectory = Vec::new();
    let base_every = steps_per_tick(BaseSide::driver_hz(config), "rates.base_cmd_hz")?;
    let arm_every = steps_per_tick(ArmSide::driver_hz(config), "rates.arm_driver_hz")?;
    let expert_arm_every = steps_per_tick(config.rates.policy_hz, "rates.policy_hz")?;
    let mut world = SimWorld::from_config(spec, config)?;
    let mut rig = RigRenderer::new(image_size);
    let mut inbox = Inbox::default();
    let (mut base_expert, mut arm_expert) = (BaseExpert::new(), ArmExpert::new());
    let mut base = Pilot::new(config, base, spec.seed)?;
    let mut arm = Pilot::new(config, arm, spec.seed)?;
    let mut handovers = Vec::new();
    let mut operated = OperatedTicks::default();
    let mut digests = CommandDigests::default();
    let mut a_quad = [0.0, 0.0, 0.0, 0.0, config.limits.base.nominal_height];
    // The sides' clock before the first tick reads 0, as a lockstep controller's does (later episodes: the
    // last step of the one before).
    let mut previous_tick_ns = first_step.checked_sub(1).map_or(0, |g| CLOCK_START_NS + g * DT_NS);
    while !world.done() {
        let g = first_step + world.steps;
        let now = CLOCK_START_NS + g * DT_NS;
        inbox.deliver(&world, &mut rig, now, previous_tick_ns);
        if let Some(c) = coordinator.as_mut().filter(|c| g.is_multiple_of(c.every)) {
            if let Some(z) = c.tick(&inbox, now, &config.safety)? {
                rho_trace.push(PhaseSample {
                    time_s: world.time_s,
                    rho: z.rho.clone(),
                    progress: z.progress,
                    true_phase: falcon_sim::phase_truth::true_phase(&world).ok(),
                });
                // Received at the next tick's clock, as the sides receive every other stream in lockstep.
                inbox.latent = Some(Received { value: z, received_ns: now });
            }
        }
        previous_tick_ns = now;
        if g.is_multiple_of(expert_arm_every) {
            trajectory.push(TrajectorySample::of(&world));
        }
        if g.is_multiple_of(base_every) {
            let command = match &mut base {
                Pilot::Expert(driver) => {
                    if let Some(state) = &inbox.base {
                        driver.observe(&state.value);
                    }
                    driver.set_goal(base_expert.act(&world), CommandSource::Policy);
                    driver.step(SafetyState::Running, DT * base_every as f32, now)
                }
                pilot => {
                    let perception = inbox.perception(&BaseSide::CAMERAS, &inbox.base);
                    pilot.tick(&world, now, &perception, &mut handovers, &mut operated.base)
                }
            };
            if let Some(cmd) = command {
                digests.base.add(&cmd)?;
                a_quad = cmd.as_array();
            }
        }
        if g.is_multiple_of(arm_every) {
            let command = match &mut arm {
                Pilot::Expert(driver) => {
                    if let Some(state) = &inbox.arm {
                        driver.observe(&state.value);
                    }
                    if g.is_multiple_of(expert_arm_every) {
                        if let Some(t) = arm_expert.act(&world) {
                            driver.set_goal(ArmAction { pose: t.pose, gripper: t.gripper }, CommandSource::Policy);
                        }
                    }
                    driver.step(SafetyState::Running, DT * arm_every as f32, now)
                }
                pilot => {
                    let perception = inbox.perception(&ArmSide::CAMERAS, &inbox.arm);
                    pilot.tick(&world, now, &perception, &mut handovers, &mut operated.arm)
                }
            };
            if let Some((target, joints)) = command {
                digests.arm_target.add(&target)?;
                digests.arm_joints.add(&joints)?;
                world.command_arm(joints.positions, joints.gripper);
            }
        }
        world.step(a_quad);
    }
    let ik_failures = match &arm {
        Pilot::Expert(driver) => driver.ik_failures(),
        Pilot::Policy(side, _) | Pilot::Operator(side, _) => side.driver().ik_failures(),
    };
    trajectory.push(TrajectorySample::of(&world));
    Ok(EpisodeRun {
        report: report(&world, ik_failures),
        commands: digests,
        phases: rho_trace,
        trajectory,
        handovers,
        operated_ticks: operated,
    })
}
