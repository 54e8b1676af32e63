//! The machinery both agents share: their watched inputs and a policy runner that executes action chunks with
//! a receding horizon while inference runs on its own thread (so a slow policy never stalls the driver loop).

use std::collections::{BTreeSet, VecDeque};
use std::sync::mpsc;
use std::time::Instant;

use crate::chunk::ChunkQueue;
use crate::config::{CameraSources, SafetyConfig};
use crate::msg::{Camera, CameraFrame, EStop, Latent};
use crate::safety::StopReason;
use crate::transport::{Latest, Node, Subscription};
use crate::WireMessage;

/// A visuomotor policy: observation window in, action chunk out. Implemented by the diffusion policy (and, in
/// tests only, by doubles).
pub trait Policy<O, A>: Send {
    fn name(&self) -> String;
    /// Content hash of the checkpoint, reported in status and recordings.
    fn checkpoint_hash(&self) -> String;
    /// Observations per inference (paper: 2).
    fn obs_horizon(&self) -> usize;
    /// Actions executed from each chunk before re-planning (paper: 8).
    fn n_execute(&self) -> usize;
    /// Predicts a chunk whose first action belongs to the tick of the newest observation in `window`.
    fn infer(&mut self, window: &[O]) -> anyhow::Result<Vec<A>>;
}

/// What an agent subscribes to: `z_t`, its own cameras, its own state, and estop. Nothing else.
pub struct AgentInputs<S> {
    pub latent: Latest<Latent>,
    pub cameras: Vec<(Camera, Latest<CameraFrame>)>,
    pub state: Latest<S>,
    pub estop: Latest<EStop>,
    _subscriptions: Vec<Subscription>,
}

impl<S: WireMessage + Clone> AgentInputs<S> {
    /// Subscribes `cameras` from where `sources` says each comes from (native keys unless configured).
    pub fn subscribe(
        node: &Node,
        cameras: &[Camera],
        sources: &CameraSources,
        state_key: String,
    ) -> anyhow::Result<Self> {
        let keys = node.keys().clone();
        let (latent, s1) = node.subscribe_latest::<Latent>(keys.latent())?;
        let (state, s2) = node.subscribe_latest::<S>(state_key)?;
        let (estop, s3) = node.subscribe_latest::<EStop>(keys.estop())?;
        let mut subscriptions = vec![s1, s2, s3];
        let mut slots = Vec::new();
        for &camera in cameras {
            let (slot, sub) = node.subscribe_camera(camera, sources.get(camera))?;
            slots.push((camera, slot));
            subscriptions.push(sub);
        }
        Ok(Self { latent, cameras: slots, state, estop, _subscriptions: subscriptions })
    }

    pub fn camera(&self, camera: Camera) -> Option<CameraFrame> {
        self.cameras.iter().find(|(c, _)| *c == camera).and_then(|(_, s)| s.get()).map(|(f, _)| f)
    }

    pub fn estop_engaged(&self) -> bool {
        self.estop.get().is_some_and(|(e, _)| e.engaged)
    }

    /// Stop reasons from staleness (receipt time on the local clock) and estop.
    pub fn stop_reasons(&self, now_ns: u64, safety: &SafetyConfig, needs_perception: bool) -> BTreeSet<StopReason> {
        let stale = |received: Option<u64>, timeout_ms: u64| crate::safety::is_stale(received, now_ns, timeout_ms);
        let mut reasons = BTreeSet::new();
        if self.estop_engaged() {
            reasons.insert(StopReason::EStop);
        }
        if stale(self.state.received_ns(), safety.state_timeout_ms) {
            reasons.insert(StopReason::StateStale);
        }
        if needs_perception {
            if safety.require_latent && stale(self.latent.received_ns(), safety.latent_timeout_ms) {
                reasons.insert(StopReason::LatentStale);
            }
            for (camera, slot) in &self.cameras {
                if stale(slot.received_ns(), safety.camera_timeout_ms) {
                    reasons.insert(StopReason::CameraStale((*camera).into()));
                }
            }
        }
        reasons
    }
}

struct Request<O> {
    window: Vec<O>,
    tick: u64,
    epoch: u64,
}

struct Response<A> {
    result: anyhow::Result<Vec<A>>,
    tick: u64,
    epoch: u64,
    millis: f64,
}

/// What the driver should do after [`PolicyRunner::step`].
#[derive(Debug, Clone, PartialEq)]
pub enum PolicyStep<A> {
    /// Not a policy tick (or no observation yet): keep the current goal.
    NotDue,
    /// Follow this action.
    Act(A),
    /// No action for this tick (stopped, or the chunk ran out): drop the goal and hold.
    Hold,
}

/// Runs a policy on a worker thread and hands out one action per policy tick.
pub struct PolicyRunner<O, A> {
    requests: mpsc::Sender<Request<O>>,
    responses: mpsc::Receiver<Response<A>>,
    queue: ChunkQueue<A>,
    window: VecDeque<O>,
    obs_horizon: usize,
    in_flight: bool,
    /// Bumped on reset: a chunk planned before the reset is discarded when it arrives.
    epoch: u64,
    pub last_inference_ms: f64,
    pub inferences: u64,
    pub failures: u64,
}

impl<O: Clone + Send + 'static, A: Clone + Send + 'static> PolicyRunner<O, A> {
    pub fn spawn(mut policy: Box<dyn Policy<O, A>>) -> Self {
        let (req_tx, req_rx) = mpsc::channel::<Request<O>>();
        let (resp_tx, resp_rx) = mpsc::channel::<Response<A>>();
        let obs_horizon = policy.obs_horizon().max(1);
        let n_execute = policy.n_execute();
        std::thread::Builder::new()
            .name("policy".into())
            .spawn(move || {
                while let Ok(req) = req_rx.recv() {
                    let t0 = Instant::now();
                    let result = policy.infer(&req.window);
                    let millis = t0.elapsed().as_secs_f64() * 1e3;
                    if resp_tx.send(Response { result, tick: req.tick, epoch: req.epoch, millis }).is_err() {
                        break;
                    }
                }
            })
            .expect("spawning the policy thread");
        Self {
            requests: req_tx,
            responses: resp_rx,
            queue: ChunkQueue::new(n_execute),
            window: VecDeque::new(),
            obs_horizon,
            in_flight: false,
            epoch: 0,
            last_inference_ms: 0.0,
            inferences: 0,
            failures: 0,
        }
    }

    /// Advances to policy tick `tick` with the observation taken now; returns the action for this tick, if any.
    pub fn tick(&mut self, tick: u64, obs: O) -> Option<A> {
        self.window.push_back(obs);
        while self.window.len() > self.obs_horizon {
            self.window.pop_front();
        }
        while let Ok(resp) = self.responses.try_recv() {
            self.in_flight = false;
            self.last_inference_ms = resp.millis;
            if resp.epoch != self.epoch {
                continue;
            }
            match resp.result {
                Ok(chunk) => {
                    self.inferences += 1;
                    self.queue.install(chunk, resp.tick, tick);
                }
                Err(e) => {
                    self.failures += 1;
                    tracing::error!("policy inference failed: {e:#}");
                }
            }
        }
        let action = self.queue.pop(tick);
        if self.queue.needs_refill() && !self.in_flight && self.window.len() == self.obs_horizon {
            let window: Vec<O> = self.window.iter().cloned().collect();
            if self.requests.send(Request { window, tick, epoch: self.epoch }).is_ok() {
                self.in_flight = true;
            }
        }
        action
    }

    /// One control-loop pass of a policy-driven side: on each policy tick, runs the policy when nothing stops the
    /// side (`clear`) and an observation exists, and forgets the plan while the side is stopped, so it never
    /// resumes from a plan made before the stop.
    pub fn step(
        &mut self,
        ticker: &mut PolicyTicker,
        now_ns: u64,
        clear: bool,
        observe: impl FnOnce(u64) -> Option<O>,
    ) -> PolicyStep<A> {
        let Some(tick) = ticker.due(now_ns) else { return PolicyStep::NotDue };
        if !clear {
            self.reset();
            return PolicyStep::Hold;
        }
        match observe(tick) {
            Some(obs) => self.tick(tick, obs).map_or(PolicyStep::Hold, PolicyStep::Act),
            None => PolicyStep::NotDue,
        }
    }

    /// Forgets the queued chunk and history (after a safe-stop or an episode reset), so stale plans never run.
    pub fn reset(&mut self) {
        self.queue.clear();
        self.window.clear();
        self.epoch += 1;
    }

    pub fn skipped_late(&self) -> u64 {
        self.queue.skipped_late
    }
}

/// Policy ticks on the program clock (`now / period`), so lockstep simulation and wall time behave alike.
#[derive(Debug, Clone)]
pub struct PolicyTicker {
    period_ns: u64,
    last: Option<u64>,
}

impl PolicyTicker {
    pub fn new(hz: f64) -> Self {
        Self { period_ns: (1e9 / hz) as u64, last: None }
    }

    /// The new tick number when a policy tick boundary was crossed since the last call.
    pub fn due(&mut self, now_ns: u64) -> Option<u64> {
        let tick = now_ns / self.period_ns;
        (self.last != Some(tick)).then(|| {
            self.last = Some(tick);
            tick
        })
    }
}

/// A teleop input wired into an agent loop: quit and estop are handled here, the rest goes to the side.
pub struct TeleopSession {
    input: Box<dyn crate::teleop::TeleopInput>,
    started: Instant,
    estop: crate::transport::Publisher<EStop>,
    role: crate::Role,
}

impl TeleopSession {
    pub fn new(node: &Node, input: Box<dyn crate::teleop::TeleopInput>) -> anyhow::Result<Self> {
        tracing::info!(role = %node.role(), input = %input.describe(), "side under teleoperation");
        let estop = node.publisher::<EStop>(node.keys().estop())?;
        Ok(Self { input, started: Instant::now(), estop, role: node.role() })
    }

    /// Polls the input; `apply` maps side events and returns false for ones the side does not know.
    pub fn poll(
        &mut self,
        now_ns: u64,
        shutdown: &crate::cli::Shutdown,
        mut apply: impl FnMut(&crate::teleop::TeleopEvent) -> bool,
    ) -> anyhow::Result<()> {
        use crate::teleop::TeleopEvent;
        for event in self.input.poll(self.started.elapsed()) {
            match &event {
                TeleopEvent::Quit => shutdown.request(),
                TeleopEvent::EStop(engaged) => {
                    let reason = if *engaged { "operator engaged estop" } else { "operator released estop" };
                    let msg = EStop {
                        stamp_ns: now_ns,
                        engaged: *engaged,
                        source: self.role.name().into(),
                        reason: reason.into(),
                    };
                    self.estop.put(&msg)?;
                }
                other => {
                    if !apply(other) {
                        tracing::warn!(role = %self.role, "teleop event {other:?} has no meaning on this side");
                    }
                }
            }
        }
        Ok(())
    }
}
