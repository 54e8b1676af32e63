//! The simulator on Zenoh: the world published and commanded exactly as the real robot's drivers are.
//!
//! Streams (keys under `falcon/{robot}/`):
//!
//! | key | direction | rate | content |
//! |---|---|---|---|
//! | `arm/state`, `base/state` | out | 50 Hz | proprioception ([`SimWorld::arm_state`], [`SimWorld::base_state`]) |
//! | `cam/wrist`, `cam/head` | out | 15 Hz | RGB frames rendered by [`WorldScene`] |
//! | `cam/body` | out | 60 Hz | RGB frames (fisheye) |
//! | `episode` | out | per episode | `Reset`, `Start`, then `Result` (or `Stop` on shutdown) |
//! | `clock` | out | every step, lockstep only | [`ClockTick`] |
//! | `base/cmd` | in | | `a_quad`; the newest is held, zero velocity when none or older than 300 ms |
//! | `arm/joint_cmd` | in | | arm joint targets, applied with [`SimWorld::command_arm`] (held when none) |
//!
//! The world steps at [`DT`] (100 Hz). Rates are counted in world steps, so a stream's count per simulated
//! second is exact (60 body frames every 100 steps).
//!
//! # Modes
//!
//! - [`SimMode::Realtime`]: one step per 10 ms of wall time; stamps are wall time; a base command is stale when it
//!   was *received* more than 300 ms (wall) ago.
//! - [`SimMode::Lockstep`]: simulated time advances only when every expected controller has answered. Stamps are
//!   sim time: step `g` (counted over all episodes of the run) is at `CLOCK_START_NS + g * DT_NS`. The sim clock
//!   starts at 1 s so that commands a controller stamped before its first tick (its sim clock reads 0) never
//!   count as answers. Sensor streams run on the episode's own step count
//!   (every episode starts with all of them due), so `falcon_eval::run_episode_from` replays any episode of a
//!   run exactly. Controllers run with `[clock] source = "sim"` and stamp their commands from it.
//!
//! ## What "answered" means (lockstep)
//!
//! Each step `g` at sim time `t`:
//!
//! 1. the sim publishes the streams due at `g` (stamped `t`), then `ClockTick { sim_time_ns: t, step: g }`;
//! 2. a controller is *due* at `g` when `g % every == 0`, with `every` = world rate / its command rate
//!    (`base`: `rates.base_cmd_hz`, 50 Hz -> every 2nd step; `arm`: `rates.arm_driver_hz`, 100 Hz -> every step);
//! 3. a due controller has *answered* when the newest command received on its key (`base/cmd` or
//!    `arm/joint_cmd`) carries `stamp_ns >= t`;
//! 4. the sim waits until every due, expected (`--wait-for`) controller has answered, re-publishing the tick
//!    every 50 ms meanwhile (a tick lost before Zenoh propagated a subscription is recovered that way);
//! 5. then it applies the newest commands and steps the world to `t + DT`.
//!
//! A controller that has not answered within the answer timeout is logged, counted in
//! [`BridgeSummary::lockstep_timeouts`] and considered *absent*: the sim stops waiting for it until a new command
//! arrives from it, after which it is waited for again. So a dead controller slows the simulation once, not on
//! every step.

use std::collections::BTreeMap;
use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration, Instant};

use falcon_common::cli::Shutdown;
use falcon_common::clock::SimTime;
use falcon_common::config::FalconConfig;
use falcon_common::msg::{
    ArmJointCommand, ArmState, BaseCommand, BaseState, Camera, CameraFrame, ClockTick, EpisodeControl,
};
use falcon_common::rate::RateLoop;
use falcon_common::transport::{Node, Publisher, Subscription};
use falcon_common::{Clock, Role};

use crate::episode::{report, EpisodeReport};
use crate::scene::WorldScene;
use crate::sim::{EpisodeSpec, SimWorld, DT};
use crate::task::TaskDef;

/// One world step in nanoseconds.
pub const DT_NS: u64 = 10_000_000;
/// World steps per simulated second.
pub const STEPS_PER_S: u64 = 100;
/// Sim time of the first step of a lockstep run.
pub const CLOCK_START_NS: u64 = 1_000_000_000;
/// State streams (`arm/state`, `base/state`).
pub const STATE_HZ: u64 = 50;
/// Camera rates (paper Sec. IV-B).
pub fn camera_hz(camera: Camera) -> u64 {
    match camera {
        Camera::Body => 60,
        Camera::Wrist | Camera::Head => 15,
    }
}
/// Real time between an episode's reset and its first step (see `forget_commands`).
const RESET_GRACE: Duration = Duration::from_millis(200);
/// How often the tick is re-published while the sim waits for answers.
const TICK_RESEND: Duration = Duration::from_millis(50);
/// How often a waiting lockstep step sends its newest observations again.
const OBSERVATION_RESEND: Duration = Duration::from_secs(1);

/// The newest states and frames (by camera index) the simulator published.
#[derive(Default)]
struct LastPublished {
    states: Option<(ArmState, BaseState)>,
    frames: BTreeMap<usize, CameraFrame>,
}

/// Whether a stream of `hz` has a message at step `g` of an episode (exactly `hz` messages per 100 steps).
pub fn due(g: u64, hz: u64) -> bool {
    g == 0 || (g * hz) / STEPS_PER_S != ((g - 1) * hz) / STEPS_PER_S
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SimMode {
    Realtime,
    Lockstep,
}

impl std::str::FromStr for SimMode {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "realtime" => Ok(SimMode::Realtime),
            "lockstep" => Ok(SimMode::Lockstep),
            other => Err(format!("unknown sim mode `{other}` (realtime, lockstep)")),
        }
    }
}

/// A controller the lockstep sim can wait for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Controller {
    /// Answers on `base/cmd`.
    Base,
    /// Answers on `arm/joint_cmd`.
    Arm,
}

impl Controller {
    pub fn name(self) -> &'static str {
        match self {
            Controller::Base => "base",
            Controller::Arm => "arm",
        }
    }

    /// Parses `base,arm` (or `none` / empty for no controller).
    pub fn parse_list(s: &str) -> Result<Vec<Controller>, String> {
        let mut out = Vec::new();
        for part in s.split(',').map(str::trim).filter(|p| !p.is_empty() && *p != "none") {
            let c = match part {
                "base" => Controller::Base,
                "arm" => Controller::Arm,
                other => return Err(format!("unknown controller `{other}` (base, arm, none)")),
            };
            if !out.contains(&c) {
                out.push(c);
            }
        }
        Ok(out)
    }
}

/// What to run and how.
#[derive(Debug, Clone)]
pub struct BridgeOptions {
    pub task: TaskDef,
    pub region: String,
    /// Episode `i` uses seed `seed + i`.
    pub seed: u64,
    pub episodes: u64,
    pub mode: SimMode,
    /// Square camera resolution in pixels.
    pub image_size: u32,
    /// Render and publish the cameras (off: states, episode and clock only, much faster).
    pub cameras: bool,
    /// Lockstep: the controllers to wait for.
    pub wait_for: Vec<Controller>,
    /// Lockstep: how long to wait for a controller's answer before going on without it.
    pub answer_timeout: Duration,
    /// A base command older than this is replaced by zero velocity.
    pub base_cmd_timeout: Duration,
    /// Wall time between declaring the node's publishers and the first `Reset`, so that Zenoh can propagate
    /// the subscriptions of programs that are already up.
    pub startup_grace: Duration,
}

impl BridgeOptions {
    pub fn new(task: TaskDef, mode: SimMode) -> Self {
        Self {
            task,
            region: "center".into(),
            seed: 0,
            episodes: 1,
            mode,
            image_size: 96,
            cameras: true,
            wait_for: vec![Controller::Base, Controller::Arm],
            answer_timeout: Duration::from_millis(1000),
            base_cmd_timeout: Duration::from_millis(300),
            startup_grace: Duration::from_millis(300),
        }
    }
}

/// What a run did.
#[derive(Debug, Clone, Default)]
pub struct BridgeSummary {
    /// One per finished episode (`ik_failures` is 0: IK runs on the arm side, not in the sim).
    pub reports: Vec<EpisodeReport>,
    /// World steps over all episodes.
    pub steps: u64,
    /// Messages published per key.
    pub published: BTreeMap<String, u64>,
    /// Valid commands received on `base/cmd` and `arm/joint_cmd`.
    pub base_cmds: u64,
    pub arm_cmds: u64,
    /// Steps the base ran at zero velocity because no fresh command was there.
    pub base_cmd_missing_steps: u64,
    /// Lockstep: answers that did not come in time.
    pub lockstep_timeouts: u64,
    /// Realtime: steps that started more than a period late.
    pub overruns: u64,
}

/// Called at every step with the world and the step's tick, after the step's streams were published and before
/// the tick goes out (lockstep) or the commands are applied: a test's or a tool's window on the privileged
/// world. Nothing of it reaches the agents.
pub type Tap<'a> = &'a mut dyn FnMut(&SimWorld, &ClockTick);

#[derive(Debug, Default)]
struct Inbox {
    base: Option<BaseCommand>,
    base_received_ns: u64,
    base_count: u64,
    arm: Option<ArmJointCommand>,
    arm_count: u64,
}

impl Inbox {
    fn count(&self, c: Controller) -> u64 {
        match c {
            Controller::Base => self.base_count,
            Controller::Arm => self.arm_count,
        }
    }

    fn stamp(&self, c: Controller) -> Option<u64> {
        match c {
            Controller::Base => self.base.map(|m| m.stamp_ns),
            Controller::Arm => self.arm.map(|m| m.stamp_ns),
        }
    }
}

#[derive(Default)]
struct Shared {
    inbox: Mutex<Inbox>,
    arrived: Condvar,
}

struct Streams {
    arm_state: Publisher<ArmState>,
    base_state: Publisher<BaseState>,
    cameras: Vec<(Camera, Publisher<CameraFrame>)>,
    episode: Publisher<EpisodeControl>,
    clock: Option<Publisher<ClockTick>>,
}

/// Runs `options.episodes` episodes on `node` (which should hold [`Role::Simulator`](falcon_common::Role)) until
/// they are done or `shutdown` is requested.
pub fn run(
    node: &Node,
    config: &FalconConfig,
    options: &BridgeOptions,
    shutdown: &Shutdown,
    tap: Option<Tap<'_>>,
) -> anyhow::Result<BridgeSummary> {
    Bridge::new(node, config, options)?.run(shutdown, tap)
}

/// `falcon-sim run`: opens the simulator's node (sim time in lockstep), runs until the episodes are done or
/// SIGINT/SIGTERM, and prints one line per episode.
pub fn run_command(config: &FalconConfig, options: &BridgeOptions) -> anyhow::Result<()> {
    let shutdown = Shutdown::install()?;
    let clock = match options.mode {
        SimMode::Lockstep => Clock::Sim(SimTime::default()),
        SimMode::Realtime => Clock::Wall,
    };
    let node = Node::open(config, Role::Simulator, clock)?;
    tracing::info!(
        mode = ?options.mode,
        task = %options.task.id,
        region = %options.region,
        seed = options.seed,
        episodes = options.episodes,
        wait_for = ?options.wait_for,
        "simulator up"
    );
    let summary = run(&node, config, options, &shutdown, None)?;
    for r in &summary.reports {
        let stages: Vec<String> = r
            .stages
            .iter()
            .map(|s| format!("{}:{}@{:.1}s", s.stage, if s.success { "ok" } else { "FAIL" }, s.at_s))
            .collect();
        println!(
            "seed {:3} {} {:5.1}s  {}  ({})",
            r.seed,
            if r.success { "success" } else { "failure" },
            r.duration_s,
            stages.join(" "),
            r.reason
        );
    }
    let successes = summary.reports.iter().filter(|r| r.success).count();
    println!(
        "{} {}: {successes}/{} episodes succeeded; {} steps, base/cmd {} arm/joint_cmd {} received, {} steps without a \
         fresh base command, {} lockstep timeouts, {} realtime overruns, {} payloads dropped",
        options.task.id,
        options.region,
        summary.reports.len(),
        summary.steps,
        summary.base_cmds,
        summary.arm_cmds,
        summary.base_cmd_missing_steps,
        summary.lockstep_timeouts,
        summary.overruns,
        node.dropped()
    );
    Ok(())
}

struct Bridge<'n> {
    node: &'n Node,
    config: FalconConfig,
    options: BridgeOptions,
    streams: Streams,
    shared: Arc<Shared>,
    _subs: Vec<Subscription>,
    summary: BridgeSummary,
    seq: BTreeMap<&'static str, u64>,
    /// Lockstep: controller -> its command count when it was marked absent.
    absent: BTreeMap<Controller, u64>,
    every: BTreeMap<Controller, u64>,
    warned_wall_stamps: bool,
    /// The newest states and frames published, sent again while a lockstep step waits (see `wait_for_answers`).
    last_published: LastPublished,
    last_status: Instant,
}

impl<'n> Bridge<'n> {
    fn new(node: &'n Node, config: &FalconConfig, options: &BridgeOptions) -> anyhow::Result<Self> {
        let keys = node.keys().clone();
        let streams = Streams {
            arm_state: node.publisher(keys.arm_state())?,
            base_state: node.publisher(keys.base_state())?,
            cameras: if options.cameras {
                Camera::ALL.iter().map(|&c| Ok((c, node.publisher(keys.camera(c))?))).collect::<anyhow::Result<_>>()?
            } else {
                Vec::new()
            },
            episode: node.publisher(keys.episode())?,
            clock: match options.mode {
                SimMode::Lockstep => Some(node.publisher(keys.clock())?),
                SimMode::Realtime => None,
            },
        };
        let shared = Arc::new(Shared::default());
        let base_sub = {
            let shared = shared.clone();
            let clock = node.clock().clone();
            node.subscribe(keys.base_cmd(), move |cmd: BaseCommand| {
                let mut inbox = shared.inbox.lock().unwrap();
                inbox.base = Some(cmd);
                inbox.base_received_ns = clock.now_ns();
                inbox.base_count += 1;
                shared.arrived.notify_all();
            })?
        };
        let arm_sub = {
            let shared = shared.clone();
            node.subscribe(keys.arm_joint_cmd(), move |cmd: ArmJointCommand| {
                let mut inbox = shared.inbox.lock().unwrap();
                inbox.arm = Some(cmd);
                inbox.arm_count += 1;
                shared.arrived.notify_all();
            })?
        };
        let steps_every = |hz: f64| ((STEPS_PER_S as f64 / hz).round() as u64).max(1);
        let every = BTreeMap::from([
            (Controller::Base, steps_every(config.rates.base_cmd_hz)),
            (Controller::Arm, steps_every(config.rates.arm_driver_hz)),
        ]);
        anyhow::ensure!(options.image_size > 0, "image size must be positive");
        debug_assert_eq!((DT as f64 * 1e9).round() as u64, DT_NS, "DT_NS must match the world step");
        Ok(Self {
            node,
            config: config.clone(),
            options: options.clone(),
            streams,
            shared,
            _subs: vec![base_sub, arm_sub],
            summary: BridgeSummary::default(),
            seq: BTreeMap::new(),
            absent: BTreeMap::new(),
            every,
            warned_wall_stamps: false,
            last_published: LastPublished::default(),
            last_status: Instant::now() - Duration::from_secs(1),
        })
    }

    fn next_seq(&mut self, stream: &'static str) -> u64 {
        let s = self.seq.entry(stream).or_insert(0);
        *s += 1;
        *s
    }

    fn count(&mut self, key: &str) {
        *self.summary.published.entry(key.to_string()).or_insert(0) += 1;
    }

    fn put_episode(&mut self, msg: EpisodeControl) -> anyhow::Result<()> {
        tracing::info!(?msg, "episode");
        if matches!(msg, EpisodeControl::Reset { .. }) {
            self.last_published = LastPublished::default(); // nothing of the last episode is sent again
        }
        self.streams.episode.put(&msg)?;
        let key = self.streams.episode.key().to_string();
        self.count(&key);
        Ok(())
    }

    /// Stamp of global step `g`: sim time in lockstep, the node's (wall) clock in realtime.
    fn stamp(&self, g: u64) -> u64 {
        match self.options.mode {
            SimMode::Lockstep => CLOCK_START_NS + g * DT_NS,
            SimMode::Realtime => self.node.clock().now_ns(),
        }
    }

    fn run(mut self, shutdown: &Shutdown, mut tap: Option<Tap<'_>>) -> anyhow::Result<BridgeSummary> {
        std::thread::sleep(self.options.startup_grace);
        // The schedule starts after the grace, so the first step is not an overrun.
        let mut rate = RateLoop::new(STEPS_PER_S as f64);
        let mut g: u64 = 0;
        for i in 0..self.options.episodes {
            if shutdown.requested() {
                break;
            }
            let episode_id = i;
            let spec = EpisodeSpec {
                task: self.options.task.clone(),
                region: self.options.region.clone(),
                seed: self.options.seed + i,
            };
            let mut world = SimWorld::from_config(&spec, &self.config)?;
            let mut scene = self.options.cameras.then(|| WorldScene::new(&world));
            self.put_episode(EpisodeControl::Reset {
                episode_id,
                task_id: spec.task.id.clone(),
                seed: spec.seed,
                region: spec.region.clone(),
            })?;
            if i > 0 {
                self.forget_commands(&mut rate);
            }
            self.put_episode(EpisodeControl::Start { episode_id })?;
            while !world.done() {
                if shutdown.requested() {
                    self.put_episode(EpisodeControl::Stop { episode_id, reason: "simulator shut down".into() })?;
                    return self.finish(rate);
                }
                if self.options.mode == SimMode::Realtime {
                    rate.wait();
                }
                let t = self.stamp(g);
                if let Clock::Sim(sim) = self.node.clock() {
                    sim.advance_to(t);
                }
                let tick = ClockTick { sim_time_ns: t, step: g };
                self.publish_streams(&world, scene.as_mut(), world.steps, t)?;
                if let Some(tap) = tap.as_mut() {
                    tap(&world, &tick);
                }
                if let Some(clock) = &self.streams.clock {
                    clock.put(&tick)?;
                    let key = clock.key().to_string();
                    self.count(&key);
                    self.wait_for_answers(&tick)?;
                }
                let a_quad = self.apply_commands(&mut world, t);
                world.step(a_quad);
                g += 1;
                self.summary.steps += 1;
                self.status(episode_id, &world, rate.stats.overruns);
            }
            let r = report(&world, 0);
            self.put_episode(EpisodeControl::Result {
                episode_id,
                success: r.success,
                reason: r.reason.clone(),
                stages: r.stages.clone(),
                duration_s: r.duration_s,
            })?;
            self.summary.reports.push(r);
        }
        self.finish(rate)
    }

    fn finish(mut self, rate: RateLoop) -> anyhow::Result<BridgeSummary> {
        let inbox = self.shared.inbox.lock().unwrap();
        self.summary.base_cmds = inbox.base_count;
        self.summary.arm_cmds = inbox.arm_count;
        drop(inbox);
        if self.options.mode == SimMode::Realtime {
            self.summary.overruns = rate.stats.overruns;
            tracing::info!(loop_stats = %rate.stats.summary(), "realtime loop");
        }
        Ok(self.summary)
    }

    /// The sensors due on `step` of the episode (each stream on the episode's own steps), stamped `t`.
    fn publish_streams(
        &mut self,
        world: &SimWorld,
        scene: Option<&mut WorldScene>,
        step: u64,
        t: u64,
    ) -> anyhow::Result<()> {
        if due(step, STATE_HZ) {
            let seq = self.next_seq("arm/state");
            let arm = world.arm_state(seq, t);
            self.streams.arm_state.put(&arm)?;
            let seq = self.next_seq("base/state");
            let base = world.base_state(seq, t);
            self.streams.base_state.put(&base)?;
            self.last_published.states = Some((arm, base));
            for key in [self.streams.arm_state.key().to_string(), self.streams.base_state.key().to_string()] {
                self.count(&key);
            }
        }
        let Some(scene) = scene else { return Ok(()) };
        let due_cameras: Vec<usize> =
            (0..self.streams.cameras.len()).filter(|&i| due(step, camera_hz(self.streams.cameras[i].0))).collect();
        if due_cameras.is_empty() {
            return Ok(());
        }
        scene.update(world);
        for i in due_cameras {
            let camera = self.streams.cameras[i].0;
            let seq = self.next_seq(camera.name());
            let frame = scene.render(world, camera, self.options.image_size, seq, t);
            self.streams.cameras[i].1.put(&frame)?;
            self.last_published.frames.insert(i, frame);
            let key = self.streams.cameras[i].1.key().to_string();
            self.count(&key);
        }
        Ok(())
    }

    /// The newest states and camera frames, again (same stamps and sequence numbers).
    fn republish_observations(&mut self) -> anyhow::Result<()> {
        if let Some((arm, base)) = &self.last_published.states {
            self.streams.arm_state.put(arm)?;
            self.streams.base_state.put(base)?;
        }
        for (i, frame) in &self.last_published.frames {
            self.streams.cameras[*i].1.put(frame)?;
        }
        Ok(())
    }

    /// Lockstep: blocks until every due, expected, present controller has answered `tick` (see the module docs).
    fn wait_for_answers(&mut self, tick: &ClockTick) -> anyhow::Result<()> {
        let g = tick.step;
        let start = Instant::now();
        let deadline = start + self.options.answer_timeout;
        let mut resend_at = start + TICK_RESEND;
        let mut observations_at = start + OBSERVATION_RESEND;
        let mut inbox = self.shared.inbox.lock().unwrap();
        // Absent controllers that sent something since they were marked rejoin.
        self.absent.retain(|&c, marked| {
            let back = inbox.count(c) > *marked;
            if back {
                tracing::info!(controller = c.name(), "controller answers again; lockstep waits for it");
            }
            !back
        });
        let due: Vec<Controller> = self
            .options
            .wait_for
            .iter()
            .copied()
            .filter(|c| g.is_multiple_of(self.every[c]) && !self.absent.contains_key(c))
            .collect();
        loop {
            let missing: Vec<Controller> =
                due.iter().copied().filter(|&c| inbox.stamp(c).is_none_or(|s| s < tick.sim_time_ns)).collect();
            if missing.is_empty() {
                break;
            }
            let now = Instant::now();
            if now >= deadline {
                for c in missing {
                    self.summary.lockstep_timeouts += 1;
                    tracing::warn!(
                        controller = c.name(),
                        step = g,
                        timeout_ms = self.options.answer_timeout.as_millis() as u64,
                        "no answer to the clock tick; stepping without it until it sends again"
                    );
                    self.absent.insert(c, inbox.count(c));
                }
                break;
            }
            if now >= resend_at {
                drop(inbox);
                if let Some(clock) = &self.streams.clock {
                    clock.put(tick)?;
                }
                // A controller that joined as the step was published (its subscriptions still on their way
                // through the router) missed its observations and cannot answer: send them again, once a second.
                if now >= observations_at {
                    self.republish_observations()?;
                    observations_at = now + OBSERVATION_RESEND;
                }
                resend_at = now + TICK_RESEND;
                inbox = self.shared.inbox.lock().unwrap();
                continue;
            }
            let wake = deadline.min(resend_at);
            inbox = self.shared.arrived.wait_timeout(inbox, wake - now).unwrap().0;
        }
        if !self.warned_wall_stamps {
            for c in &self.options.wait_for {
                if inbox.stamp(*c).is_some_and(|s| s > tick.sim_time_ns + 1_000_000_000) {
                    tracing::warn!(
                        controller = c.name(),
                        "commands are stamped far ahead of sim time: is the controller on `[clock] source = \"sim\"`?"
                    );
                    self.warned_wall_stamps = true;
                }
            }
        }
        Ok(())
    }

    /// The `a_quad` for this step (newest fresh command, else zero velocity), after giving the arm its newest
    /// joint command.
    /// Between episodes: the last episode's commands must not drive the new world. The agents get
    /// [`RESET_GRACE`] of real time to take the reset in before the new episode's first state, frame or `z_t`
    /// can reach them: Zenoh orders nothing across keys, and a reset handled after the new episode's first
    /// state would forget that state too (in lockstep the wait costs no simulated time). Commands they sent
    /// before it land meanwhile, and are dropped with the rest.
    fn forget_commands(&mut self, rate: &mut RateLoop) {
        std::thread::sleep(RESET_GRACE);
        if self.options.mode == SimMode::Realtime {
            rate.restart();
        }
        let mut inbox = self.shared.inbox.lock().unwrap();
        inbox.base = None;
        inbox.arm = None;
    }

    fn apply_commands(&mut self, world: &mut SimWorld, t: u64) -> [f32; 5] {
        let inbox = self.shared.inbox.lock().unwrap();
        if let Some(cmd) = inbox.arm {
            world.command_arm(cmd.positions, cmd.gripper);
        }
        let timeout_ns = self.options.base_cmd_timeout.as_nanos() as u64;
        let fresh = inbox.base.filter(|cmd| match self.options.mode {
            // Sim time: judged by the command's own stamp (the controllers are on the sim clock).
            SimMode::Lockstep => t.saturating_sub(cmd.stamp_ns) <= timeout_ns,
            // Wall time: judged by when it arrived, immune to clock offsets between hosts.
            SimMode::Realtime => self.node.clock().now_ns().saturating_sub(inbox.base_received_ns) <= timeout_ns,
        });
        match fresh {
            Some(cmd) => cmd.as_array(),
            None => {
                self.summary.base_cmd_missing_steps += 1;
                match inbox.base {
                    // Stale: stop, keep the body pose last asked for.
                    Some(cmd) => [0.0, 0.0, 0.0, cmd.pitch, cmd.height],
                    None => [0.0, 0.0, 0.0, 0.0, self.config.limits.base.nominal_height],
                }
            }
        }
    }

    fn status(&mut self, episode_id: u64, world: &SimWorld, overruns: u64) {
        if self.last_status.elapsed() < Duration::from_millis(200) {
            return;
        }
        self.last_status = Instant::now();
        let inbox = self.shared.inbox.lock().unwrap();
        self.node.set_status(serde_json::json!({
            "mode": format!("{:?}", self.options.mode).to_lowercase(),
            "episode_id": episode_id,
            "task": world.task.id,
            "seed": world.seed,
            "sim_time_s": world.time_s,
            "stage": world.stage().map(|s| s.name()),
            // For measuring the coordinator's phase belief against (never an input to any program).
            "true_phase": crate::phase_truth::true_phase(world).ok(),
            "steps": self.summary.steps,
            "base_cmds": inbox.base_count,
            "arm_cmds": inbox.arm_count,
            "base_cmd_missing_steps": self.summary.base_cmd_missing_steps,
            "lockstep_timeouts": self.summary.lockstep_timeouts,
            "realtime_overruns": overruns,
            "absent": self.absent.keys().map(|c| c.name()).collect::<Vec<_>>(),
        }));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn streams_are_due_at_exactly_their_rate_per_simulated_second() {
        for hz in [15, 50, 60, 100] {
            for second in 0..3 {
                let n = (second * STEPS_PER_S..(second + 1) * STEPS_PER_S).filter(|&g| due(g, hz)).count();
                assert_eq!(n as u64, hz, "{hz} Hz in second {second}");
            }
        }
        assert!(due(0, 15) && due(0, 60) && due(0, STATE_HZ), "everything goes out at the first step");
        assert!((0..100).filter(|&g| due(g, STATE_HZ)).all(|g| g % 2 == 0), "states on even steps");
    }

    #[test]
    fn wait_for_lists_parse() {
        assert_eq!(Controller::parse_list("base,arm").unwrap(), vec![Controller::Base, Controller::Arm]);
        assert_eq!(Controller::parse_list(" arm , arm ").unwrap(), vec![Controller::Arm]);
        assert!(Controller::parse_list("none").unwrap().is_empty());
        assert!(Controller::parse_list("").unwrap().is_empty());
        assert!(Controller::parse_list("base,legs").unwrap_err().contains("legs"));
        assert_eq!("lockstep".parse::<SimMode>().unwrap(), SimMode::Lockstep);
        assert!("fast".parse::<SimMode>().is_err());
    }
}
