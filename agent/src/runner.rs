//! The policy runner: executes action chunks with a receding horizon while inference runs on its own thread
//! (so a slow policy never stalls the driver loop), or, on a simulated clock, within the tick that asked.

use std::collections::VecDeque;
use std::sync::mpsc;
use std::time::Instant;

use crate::chunk::ChunkQueue;
use crate::policy::{Policy, TickObserver};

/// What the policy thread is asked to do, in order.
enum Job<O> {
    Infer(Request<O>),
    /// A new episode begins: [`Policy::new_episode`].
    NewEpisode,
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

/// When a requested chunk becomes available.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Inference {
    /// On the worker thread while the driver keeps ticking (wall clock): a chunk lands some ticks later and
    /// its overdue actions are skipped (latency-aware alignment).
    Background,
    /// Within the tick that asked for it (simulated clock): simulated time does not advance while the policy
    /// thinks, so the chunk belongs to the tick of its observation and a run is deterministic.
    InTick,
    /// At the next tick (simulated clock): the chunk asked for at tick t is awaited at tick t + 1 and acts from
    /// there, as `Background` on a wall clock when inference is faster than a tick; deterministic too.
    NextTick,
}

impl Inference {
    /// The mode a program's clock calls for.
    pub fn for_clock(clock: &falcon_common::config::ClockConfig) -> Self {
        match clock.source {
            falcon_common::config::ClockSource::Wall => Inference::Background,
            falcon_common::config::ClockSource::Sim => Inference::on_sim_clock(clock.sim_inference),
        }
    }

    /// The mode of a simulated clock (in-process runs, lockstep) with chunks landing as `timing` says.
    pub fn on_sim_clock(timing: falcon_common::config::SimInference) -> Self {
        match timing {
            falcon_common::config::SimInference::InTick => Inference::InTick,
            falcon_common::config::SimInference::NextTick => Inference::NextTick,
        }
    }
}

/// Runs a policy on a worker thread and hands out one action per policy tick.
pub struct PolicyRunner<O, A> {
    requests: mpsc::Sender<Job<O>>,
    responses: mpsc::Receiver<Response<A>>,
    queue: ChunkQueue<A>,
    window: VecDeque<O>,
    obs_horizon: usize,
    inference: Inference,
    in_flight: bool,
    /// Bumped on reset: a chunk planned before the reset is discarded when it arrives.
    epoch: u64,
    needs_latent: bool,
    /// The policy's observer of every tick, if it has one ([`Policy::take_observer`]).
    observer: Option<Box<dyn TickObserver<O>>>,
    pub last_inference_ms: f64,
    pub inferences: u64,
    pub failures: u64,
}

impl<O: Clone + Send + 'static, A: Clone + Send + 'static> PolicyRunner<O, A> {
    pub fn spawn(mut policy: Box<dyn Policy<O, A>>, inference: Inference) -> Self {
        let (req_tx, req_rx) = mpsc::channel::<Job<O>>();
        let (resp_tx, resp_rx) = mpsc::channel::<Response<A>>();
        let obs_horizon = policy.obs_horizon().max(1);
        let n_execute = policy.n_execute();
        let needs_latent = policy.needs_latent();
        let observer = policy.take_observer();
        std::thread::Builder::new()
            .name("policy".into())
            .spawn(move || {
                while let Ok(job) = req_rx.recv() {
                    let req = match job {
                        Job::Infer(req) => req,
                        Job::NewEpisode => {
                            policy.new_episode();
                            continue;
                        }
                    };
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
            inference,
            in_flight: false,
            epoch: 0,
            needs_latent,
            observer,
            last_inference_ms: 0.0,
            inferences: 0,
            failures: 0,
        }
    }

    /// Whether the policy is conditioned on `z_t` (the side then stops without it).
    pub fn needs_latent(&self) -> bool {
        self.needs_latent
    }

    /// Advances to policy tick `tick` with the observation taken now; returns the action for this tick, if any.
    /// The window starts padded with the first observation, as the training data pads episode starts.
    pub fn tick(&mut self, tick: u64, obs: O) -> Option<A> {
        if let Some(observer) = self.observer.as_mut() {
            observer.observe(&obs);
        }
        while self.window.len() + 1 < self.obs_horizon {
            self.window.push_back(obs.clone());
        }
        self.window.push_back(obs);
        while self.window.len() > self.obs_horizon {
            self.window.pop_front();
        }
        while let Ok(resp) = self.responses.try_recv() {
            self.receive(resp, tick);
        }
        if self.inference == Inference::NextTick && self.in_flight {
            match self.responses.recv() {
                Ok(resp) => self.receive(resp, tick),
                Err(_) => self.in_flight = false,
            }
        }
        if self.inference == Inference::InTick && self.queue.needs_refill() && !self.in_flight && self.request(tick) {
            match self.responses.recv() {
                Ok(resp) => self.receive(resp, tick),
                Err(_) => self.in_flight = false,
            }
        }
        let action = self.queue.pop(tick);
        let asks_after = matches!(self.inference, Inference::Background | Inference::NextTick);
        if asks_after && self.queue.needs_refill() && !self.in_flight {
            self.request(tick);
        }
        action
    }

    fn request(&mut self, tick: u64) -> bool {
        let window: Vec<O> = self.window.iter().cloned().collect();
        self.in_flight = self.requests.send(Job::Infer(Request { window, tick, epoch: self.epoch })).is_ok();
        self.in_flight
    }

    fn receive(&mut self, resp: Response<A>, tick: u64) {
        self.in_flight = false;
        self.last_inference_ms = resp.millis;
        if resp.epoch != self.epoch {
            return;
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
        self.forget(false);
    }

    fn forget(&mut self, new_episode: bool) {
        self.queue.clear();
        self.window.clear();
        self.epoch += 1;
        if let Some(observer) = self.observer.as_mut() {
            observer.reset(new_episode);
        }
    }

    /// A new episode: [`reset`](Self::reset), and the policy restarts its own state before its next inference,
    /// so the episode plays as in a freshly spawned runner.
    pub fn new_episode(&mut self) {
        self.forget(true);
        // A send fails only when the policy thread is gone; the next inference request reports that.
        let _ = self.requests.send(Job::NewEpisode);
    }

    /// Actions dropped because their tick went without an action (the policy fell behind).
    pub fn skipped_late(&self) -> u64 {
        self.queue.skipped_late
    }

    /// Actions dropped because the previous chunk had served their tick (normal re-planning, not lateness).
    pub fn superseded(&self) -> u64 {
        self.queue.superseded
    }

    /// Policy ticks that found no action once the side was acting (the side held).
    pub fn underruns(&self) -> u64 {
        self.queue.underruns
    }

    /// Policy ticks before the first action after a start or reset (the first inference of each).
    pub fn warmup_ticks(&self) -> u64 {
        self.queue.warmup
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

    /// Forgets the last tick, as a new ticker: the first call after it is due.
    pub fn restart(&mut self) {
        self.last = None;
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

#[cfg(test)]
mod tests {
    use super::*;

    /// Returns `[first observation's tick * 100 + i]` for i in 0..16, so a test sees which window planned what.
    struct Echo {
        horizon: usize,
        windows: std::sync::Arc<std::sync::Mutex<Vec<Vec<u64>>>>,
    }

    impl Policy<u64, u64> for Echo {
        fn name(&self) -> String {
            "echo".into()
        }
        fn checkpoint_hash(&self) -> String {
            "none".into()
        }
        fn obs_horizon(&self) -> usize {
            self.horizon
        }
        fn n_execute(&self) -> usize {
            8
        }
        fn infer(&mut self, window: &[u64]) -> anyhow::Result<Vec<u64>> {
            self.windows.lock().unwrap().push(window.to_vec());
            let last = *window.last().unwrap();
            Ok((0..16).map(|i| last * 100 + i).collect())
        }
        /// Marked in the log of windows as an empty window.
        fn new_episode(&mut self) {
            self.windows.lock().unwrap().push(Vec::new());
        }
    }

    /// The windows each inference saw, shared with the test.
    type Windows = std::sync::Arc<std::sync::Mutex<Vec<Vec<u64>>>>;

    fn runner(inference: Inference) -> (PolicyRunner<u64, u64>, Windows) {
        let windows = std::sync::Arc::default();
        let policy = Echo { horizon: 2, windows: std::sync::Arc::clone(&windows) };
        (PolicyRunner::spawn(Box::new(policy), inference), windows)
    }

    #[test]
    fn in_tick_inference_acts_on_the_tick_that_asked_and_replans_every_n_execute() {
        let (mut r, windows) = runner(Inference::InTick);
        let actions: Vec<Option<u64>> = (0..17).map(|t| r.tick(t, t)).collect();
        assert_eq!(actions[0], Some(0), "the first chunk belongs to the first tick");
        assert_eq!(actions[7], Some(7));
        assert_eq!(actions[8], Some(800), "a new chunk from tick 8's window");
        assert_eq!(actions[16], Some(1600));
        // The window starts padded with the first observation, like the training data's episode starts.
        assert_eq!(windows.lock().unwrap()[..2], [vec![0, 0], vec![7, 8]]);
    }

    #[test]
    fn background_inference_never_blocks_and_skips_what_is_overdue() {
        let (mut r, _) = runner(Inference::Background);
        assert_eq!(r.tick(0, 0), None, "nothing to act on until the first chunk lands");
        let mut got = None;
        for t in 1..1000 {
            if let Some(a) = r.tick(t, t) {
                got = Some((t, a));
                break;
            }
            std::thread::sleep(std::time::Duration::from_millis(1));
        }
        let (t, a) = got.expect("a chunk landed");
        assert_eq!(a, t.min(7), "the action of the current tick, overdue ones skipped");
    }

    #[test]
    fn next_tick_inference_acts_from_the_tick_after_its_observation_as_on_a_wall_clock() {
        let (mut r, windows) = runner(Inference::NextTick);
        let actions: Vec<Option<u64>> = (0..16).map(|t| r.tick(t, t)).collect();
        assert_eq!(actions[0], None, "the first tick waits for the first chunk");
        assert_eq!(actions[1..8], (1..8).map(Some).collect::<Vec<_>>(), "the chunk of tick 0, from its second action");
        assert_eq!(actions[8], Some(701), "planned at tick 7, when the chunk ran out; its first action is superseded");
        assert_eq!(actions[15], Some(1401));
        assert_eq!(windows.lock().unwrap()[..], [vec![0, 0], vec![6, 7], vec![13, 14]]);
        assert_eq!((r.warmup_ticks(), r.superseded(), r.skipped_late(), r.underruns()), (1, 2, 0, 0));
    }

    #[test]
    fn a_reset_discards_the_plan_and_the_history() {
        let (mut r, windows) = runner(Inference::InTick);
        r.tick(0, 0);
        r.reset();
        assert_eq!(r.tick(5, 5), Some(500), "replanned from the new window");
        assert_eq!(windows.lock().unwrap().last().unwrap(), &vec![5, 5]);
    }

    #[test]
    fn a_new_episode_restarts_the_policy_before_its_next_inference() {
        let (mut r, windows) = runner(Inference::InTick);
        r.tick(0, 0);
        r.new_episode();
        assert_eq!(r.tick(3, 3), Some(300), "replanned from the new episode's window");
        assert_eq!(windows.lock().unwrap()[..], [vec![0, 0], vec![], vec![3, 3]]);
    }
}
