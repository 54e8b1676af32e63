//! A centralized policy — one model over both sides' cameras and states that plans both sides' actions, the
//! paper's CDP and ACT baselines — run by the two sides' own runtimes: each side keeps its [`crate::SideControl`]
//! (policy runner, action queue, safety monitor, driver), and its policy is one half of a shared
//! [`JointPolicy`]. The halves share the sides' observations through a hub, in one program (in-process
//! evaluation, or `falcon agent-centralized` driving both sides over Zenoh). A plan is made from windows that
//! end at the tick before the asking side's, and each side takes its rows of that one plan from its own tick on,
//! so both execute the same joint sample.
//!
//! Why the tick before: the sides tick at the same moments, but in an order nobody fixes (one after the other in
//! the in-process loop, on two threads racing each other in the program). At the asking side's tick `t` the other
//! side may or may not have observed `t` yet; both have always observed `t - 1` (in lockstep the simulator steps
//! on only once both sides answered). Planning at `t - 1` makes the plan the same whichever side asks first, so
//! a run repeats exactly in-process and over Zenoh, and keeps the model's input as in training (both windows
//! end at one tick); the first row a side executes is the plan's row for `t`. A side that lags (a wall clock,
//! a side that was stopped) pulls the plan back to its newest observation.

use std::collections::VecDeque;
use std::marker::PhantomData;
use std::sync::{Arc, Mutex, MutexGuard};

use anyhow::{bail, ensure};
use falcon_common::msg::{Camera, CameraFrame};

use crate::policy::TickObserver;
use crate::{Observation, Policy, Side};

/// One side's observation at one policy tick, as a centralized policy takes it.
#[derive(Debug, Clone)]
pub struct JointStep {
    pub tick: u64,
    pub stamp_ns: u64,
    pub cameras: Vec<(Camera, Option<CameraFrame>)>,
    /// The side's proprioception ([`Side::proprio`]).
    pub proprio: Vec<f32>,
}

impl JointStep {
    pub fn camera(&self, camera: Camera) -> Option<&CameraFrame> {
        self.cameras.iter().find(|(c, _)| *c == camera).and_then(|(_, f)| f.as_ref())
    }
}

/// Both sides' rows of one joint plan in physical units (a side's action vector per row): row 0 belongs to the
/// planning tick, row k to k ticks later.
#[derive(Debug, Clone, PartialEq)]
pub struct JointPlan {
    pub arm: Vec<Vec<f32>>,
    pub base: Vec<Vec<f32>>,
}

/// A model that plans both sides at once (implemented by the centralized baselines' runtimes, and in tests by
/// doubles).
pub trait JointPolicy: Send {
    fn name(&self) -> String;
    fn checkpoint_hash(&self) -> String;
    fn obs_horizon(&self) -> usize;
    /// Rows each side executes from a plan before re-planning.
    fn n_execute(&self) -> usize;
    /// Plans both sides from windows of `obs_horizon` steps that end at the same tick: rows for that tick and
    /// the ticks after it, at least `n_execute` (more let a side that asks a tick later take its rows from the
    /// same plan).
    fn plan(&mut self, arm: &[JointStep], base: &[JointStep]) -> anyhow::Result<JointPlan>;
    /// A new episode: restart the sampler's noise.
    fn new_episode(&mut self) {}
}

/// Which half.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Half {
    Arm,
    Base,
}

impl Half {
    fn index(self) -> usize {
        match self {
            Half::Arm => 0,
            Half::Base => 1,
        }
    }

    fn other(self) -> Half {
        match self {
            Half::Arm => Half::Base,
            Half::Base => Half::Arm,
        }
    }

    fn name(self) -> &'static str {
        match self {
            Half::Arm => "arm",
            Half::Base => "base",
        }
    }

    fn of<S: Side>() -> Half {
        match S::POLICY_SIDE {
            falcon_policy::Side::Arm => Half::Arm,
            falcon_policy::Side::Base => Half::Base,
        }
    }
}

/// Observations kept per side: the window plus as many ticks as a plan reaches ahead.
const HISTORY: usize = 32;

/// What both halves share besides the model: each side's recent observations and the last plan.
#[derive(Default)]
struct HubState {
    history: [VecDeque<JointStep>; 2],
    last: Option<LastPlan>,
    restart_noise: bool,
    plans: u64,
}

struct LastPlan {
    tick: u64,
    plan: JointPlan,
    taken: [bool; 2],
}

/// The windows a new plan starts from.
struct PlanRequest {
    at: u64,
    arm: Vec<JointStep>,
    base: Vec<JointStep>,
    restart_noise: bool,
}

impl HubState {
    /// Whether `half` may take its rows for `tick` from the last plan.
    fn reusable(&self, half: Half, tick: u64, n: usize) -> bool {
        self.last.as_ref().is_some_and(|l| {
            !l.taken[half.index()] && tick >= l.tick && (tick - l.tick) as usize + n <= rows_of(&l.plan, half).len()
        })
    }

    /// Windows ending at the tick before `tick` (or the newest tick both sides observed, if older); `None` while
    /// a side has no observation before `tick` (the first tick of an episode: the side holds one tick).
    fn request(&mut self, half: Half, tick: u64, horizon: usize) -> Option<PlanRequest> {
        let newest_before = |h: Half| self.history[h.index()].iter().rev().map(|s| s.tick).find(|&s| s < tick);
        let at = newest_before(half)?.min(newest_before(half.other())?);
        let request = PlanRequest {
            at,
            arm: window_at(&self.history[0], at, horizon),
            base: window_at(&self.history[1], at, horizon),
            restart_noise: self.restart_noise,
        };
        self.restart_noise = false;
        Some(request)
    }

    /// `half`'s rows from `tick` to the end of the last plan (at least `n`), marked taken. All of them, not only
    /// the `n` executed: a chunk that lands a tick or two late (inference on a wall clock) still has the rows
    /// for the ticks it lands in, as any policy's chunk has.
    fn take(&mut self, half: Half, tick: u64, n: usize) -> anyhow::Result<Vec<Vec<f32>>> {
        let Some(last) = self.last.as_mut() else { bail!("the plan was dropped by a reset while it was made") };
        last.taken[half.index()] = true;
        let rows = rows_of(&last.plan, half);
        ensure!(
            tick >= last.tick,
            "the {} side asks for tick {tick}, before the plan's tick {}",
            half.name(),
            last.tick
        );
        let offset = (tick - last.tick) as usize;
        ensure!(
            offset + n <= rows.len(),
            "the {} side's newest observation is {offset} ticks older than the {} side's, more than a plan of {} \
             rows covers: a centralized policy needs both sides observing",
            half.other().name(),
            half.name(),
            rows.len()
        );
        Ok(rows[offset..].to_vec())
    }
}

fn rows_of(plan: &JointPlan, half: Half) -> &[Vec<f32>] {
    match half {
        Half::Arm => &plan.arm,
        Half::Base => &plan.base,
    }
}

/// The last `horizon` observations up to tick `at`, padded at the front with the oldest of them (as the runner
/// pads its window at a start, and the training data an episode's start).
fn window_at(history: &VecDeque<JointStep>, at: u64, horizon: usize) -> Vec<JointStep> {
    let upto: Vec<&JointStep> = history.iter().filter(|s| s.tick <= at).collect();
    let take = &upto[upto.len().saturating_sub(horizon)..];
    let mut window: Vec<JointStep> = Vec::with_capacity(horizon);
    if let Some(first) = take.first() {
        window.extend(std::iter::repeat_n((*first).clone(), horizon - take.len()));
    }
    window.extend(take.iter().map(|s| (*s).clone()));
    window
}

/// The joint model and the state both halves share. The model has its own lock, so a side's observer never
/// waits for the other side's plan (on a wall clock, a driver loop must not stall for an inference).
#[derive(Clone)]
pub struct SharedHub {
    state: Arc<Mutex<HubState>>,
    policy: Arc<Mutex<Box<dyn JointPolicy>>>,
    n_execute: usize,
    obs_horizon: usize,
}

/// A lock whose holder panicked leaves data that stays consistent here (observations and plans are replaced
/// whole), so it is used as is.
fn locked<T: ?Sized>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}

impl SharedHub {
    pub fn new(policy: Box<dyn JointPolicy>) -> Self {
        let (n_execute, obs_horizon) = (policy.n_execute(), policy.obs_horizon().max(1));
        Self { state: Arc::default(), policy: Arc::new(Mutex::new(policy)), n_execute, obs_horizon }
    }

    /// A side's observation of a policy tick.
    pub fn observe(&self, half: Half, step: JointStep) {
        let mut state = locked(&self.state);
        let h = &mut state.history[half.index()];
        h.push_back(step);
        while h.len() > HISTORY {
            h.pop_front();
        }
    }

    /// A side forgot its history (stopped, or a new episode): its observations and the last plan go, and a new
    /// episode restarts the model's noise before the next plan.
    pub fn reset(&self, half: Half, new_episode: bool) {
        let mut state = locked(&self.state);
        state.history[half.index()].clear();
        state.last = None;
        state.restart_noise |= new_episode;
    }

    /// The rows of `half` from policy tick `tick` on (at least `n_execute`; the side executes `n_execute` of
    /// them): from the last plan if this side has not taken its rows of it yet and it reaches far enough, else
    /// from a new plan at the tick before (see the module doc). No rows (the side holds this tick) while either
    /// side has no observation before `tick`.
    pub fn rows(&self, half: Half, tick: u64) -> anyhow::Result<Vec<Vec<f32>>> {
        let n = self.n_execute;
        // One side plans at a time, and the other decides whether to reuse only once that plan is stored: two
        // sides asking at the same tick never make two plans (which would draw the sampler's noise twice).
        let mut policy = locked(&self.policy);
        let request = {
            let mut state = locked(&self.state);
            if state.reusable(half, tick, n) {
                return state.take(half, tick, n);
            }
            match state.request(half, tick, self.obs_horizon) {
                Some(request) => request,
                None => return Ok(Vec::new()),
            }
        };
        if request.restart_noise {
            policy.new_episode();
        }
        let plan = policy.plan(&request.arm, &request.base)?;
        ensure!(
            plan.arm.len() == plan.base.len() && plan.arm.len() >= n,
            "{} planned {} arm and {} base rows; both need at least {n}",
            policy.name(),
            plan.arm.len(),
            plan.base.len()
        );
        let mut state = locked(&self.state);
        state.plans += 1;
        state.last = Some(LastPlan { tick: request.at, plan, taken: [false; 2] });
        state.take(half, tick, n)
    }

    /// Plans made so far (one per joint re-planning while the sides are in step).
    pub fn plans(&self) -> u64 {
        locked(&self.state).plans
    }

    fn describe(&self) -> (String, String) {
        let policy = locked(&self.policy);
        (policy.name(), policy.checkpoint_hash())
    }
}

/// One side's half of a centralized policy, run by that side's runtime as any policy is.
pub struct HalfPolicy<S: Side> {
    hub: SharedHub,
    name: String,
    hash: String,
    obs_horizon: usize,
    n_execute: usize,
    observer: Option<Box<dyn TickObserver<Observation<S::State>>>>,
    _side: PhantomData<fn() -> S>,
}

/// Splits `policy` into the arm's and the base's halves.
pub fn split<Arm: Side, Base: Side>(
    policy: Box<dyn JointPolicy>,
) -> anyhow::Result<(HalfPolicy<Arm>, HalfPolicy<Base>)> {
    ensure!(
        Half::of::<Arm>() == Half::Arm && Half::of::<Base>() == Half::Base,
        "split takes the arm side first, then the base side"
    );
    let hub = SharedHub::new(policy);
    Ok((HalfPolicy::new(hub.clone()), HalfPolicy::new(hub)))
}

impl<S: Side> HalfPolicy<S> {
    fn new(hub: SharedHub) -> Self {
        let (name, hash) = hub.describe();
        let (obs_horizon, n_execute) = (hub.obs_horizon, hub.n_execute);
        let observer: Box<dyn TickObserver<Observation<S::State>>> =
            Box::new(HalfObserver::<S> { hub: hub.clone(), _side: PhantomData });
        Self {
            hub,
            name: format!("{name} ({} half)", Half::of::<S>().name()),
            hash,
            obs_horizon,
            n_execute,
            observer: Some(observer),
            _side: PhantomData,
        }
    }
}

impl<S: Side> Policy<Observation<S::State>, S::Action> for HalfPolicy<S> {
    fn name(&self) -> String {
        self.name.clone()
    }

    fn checkpoint_hash(&self) -> String {
        self.hash.clone()
    }

    fn obs_horizon(&self) -> usize {
        self.obs_horizon
    }

    fn n_execute(&self) -> usize {
        self.n_execute
    }

    fn infer(&mut self, window: &[Observation<S::State>]) -> anyhow::Result<Vec<S::Action>> {
        let Some(newest) = window.last() else { bail!("an empty observation window") };
        let rows = self.hub.rows(Half::of::<S>(), newest.tick)?;
        Ok(rows.iter().map(|r| S::action_from_row(r)).collect())
    }

    fn take_observer(&mut self) -> Option<Box<dyn TickObserver<Observation<S::State>>>> {
        self.observer.take()
    }
}

/// Feeds a side's every policy-tick observation and reset to the hub, on the side's runner thread.
struct HalfObserver<S: Side> {
    hub: SharedHub,
    _side: PhantomData<fn() -> S>,
}

impl<S: Side> TickObserver<Observation<S::State>> for HalfObserver<S> {
    fn observe(&mut self, o: &Observation<S::State>) {
        let step =
            JointStep { tick: o.tick, stamp_ns: o.stamp_ns, cameras: o.cameras.clone(), proprio: S::proprio(&o.state) };
        self.hub.observe(Half::of::<S>(), step);
    }

    fn reset(&mut self, new_episode: bool) {
        self.hub.reset(Half::of::<S>(), new_episode);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Plans rows that say which ticks the windows held: arm row k = [arm window ticks..., k], base likewise,
    /// 15 rows; counts noise restarts.
    struct Echo {
        restarts: Arc<Mutex<u32>>,
        n_execute: usize,
    }

    impl JointPolicy for Echo {
        fn name(&self) -> String {
            "echo".into()
        }
        fn checkpoint_hash(&self) -> String {
            "echo-hash".into()
        }
        fn obs_horizon(&self) -> usize {
            2
        }
        fn n_execute(&self) -> usize {
            self.n_execute
        }
        fn plan(&mut self, arm: &[JointStep], base: &[JointStep]) -> anyhow::Result<JointPlan> {
            let rows = |w: &[JointStep]| -> Vec<Vec<f32>> {
                (0..15).map(|k| w.iter().map(|s| s.tick as f32).chain([k as f32]).collect()).collect()
            };
            Ok(JointPlan { arm: rows(arm), base: rows(base) })
        }
        fn new_episode(&mut self) {
            *self.restarts.lock().unwrap() += 1;
        }
    }

    fn step(tick: u64) -> JointStep {
        JointStep { tick, stamp_ns: tick * 100_000_000, cameras: Vec::new(), proprio: vec![tick as f32] }
    }

    fn hub() -> (SharedHub, Arc<Mutex<u32>>) {
        let restarts = Arc::new(Mutex::new(0));
        (SharedHub::new(Box::new(Echo { restarts: Arc::clone(&restarts), n_execute: 8 })), restarts)
    }

    #[test]
    fn the_side_that_asks_first_plans_at_the_tick_before_and_the_other_takes_the_same_plan() {
        let (hub, _) = hub();
        for t in 0..5 {
            hub.observe(Half::Arm, step(t));
            hub.observe(Half::Base, step(t));
        }
        // Tick 5: the base observes and asks first; the arm's newest observation is tick 4.
        hub.observe(Half::Base, step(5));
        let base = hub.rows(Half::Base, 5).unwrap();
        assert_eq!(base.len(), 14, "the plan's 15 rows from tick 4, from tick 5 on");
        assert_eq!(base[0], vec![3.0, 4.0, 1.0], "windows end at tick 4; row 1 of the plan is tick 5's");
        hub.observe(Half::Arm, step(5));
        let arm = hub.rows(Half::Arm, 5).unwrap();
        assert_eq!(arm[0], vec![3.0, 4.0, 1.0], "the arm's rows come from the same plan");
        assert_eq!(arm[7], vec![3.0, 4.0, 8.0]);
        assert_eq!(hub.plans(), 1, "one joint plan for both sides");
    }

    /// On a wall clock the chunk lands after its tick (inference runs beside the driver loop): with one row
    /// executed per plan (ACT), only the rows past the executed one cover the tick it lands in.
    #[test]
    fn a_plan_that_lands_a_tick_late_still_has_the_row_for_the_tick_it_lands_in() {
        let hub = SharedHub::new(Box::new(Echo { restarts: Arc::default(), n_execute: 1 }));
        for t in 0..3 {
            hub.observe(Half::Arm, step(t));
            hub.observe(Half::Base, step(t));
        }
        let rows = hub.rows(Half::Arm, 2).unwrap();
        let mut queue = crate::chunk::ChunkQueue::new(1);
        queue.install(rows, 2, 3);
        assert_eq!(queue.pop(3), Some(vec![0.0, 1.0, 2.0]), "the row for tick 3 of the plan from ticks 0-1");
    }

    /// The in-process loop ticks the base first; the program's two threads tick in either order.
    #[test]
    fn the_plan_is_the_same_whichever_side_asks_first() {
        let run = |arm_first: bool| {
            let (hub, _) = hub();
            let mut rows = Vec::new();
            for t in 0..20 {
                let order = if arm_first { [Half::Arm, Half::Base] } else { [Half::Base, Half::Arm] };
                for half in order {
                    hub.observe(half, step(t));
                    // Each side asks when its 8 rows are used up (from its first rows on, every 8 ticks).
                    if t % 8 == 1 || t == 0 {
                        rows.push((half, t, hub.rows(half, t).unwrap()));
                    }
                }
            }
            rows.sort_by_key(|(half, t, _)| (half.index(), *t));
            (rows, hub.plans())
        };
        let (arm_first, plans) = run(true);
        assert_eq!(arm_first, run(false).0);
        assert_eq!(plans, 3, "ticks 1, 9 and 17: one plan each for both sides");
        let arm_at_9 = &arm_first.iter().find(|(h, t, _)| *h == Half::Arm && *t == 9).unwrap().2;
        assert_eq!(arm_at_9[0], vec![7.0, 8.0, 1.0], "planned from the windows ending at tick 8");
    }

    #[test]
    fn a_side_that_already_took_its_rows_gets_a_new_plan() {
        let (hub, _) = hub();
        for t in 0..3 {
            hub.observe(Half::Arm, step(t));
            hub.observe(Half::Base, step(t));
        }
        hub.rows(Half::Arm, 2).unwrap();
        hub.observe(Half::Arm, step(3));
        hub.observe(Half::Base, step(3));
        let again = hub.rows(Half::Arm, 3).unwrap();
        assert_eq!(again[0], vec![1.0, 2.0, 1.0], "planned anew from tick 2");
        assert_eq!(hub.plans(), 2);
    }

    #[test]
    fn no_rows_before_both_sides_observed_a_tick_and_none_from_observations_older_than_a_plan_reaches() {
        let (hub, _) = hub();
        hub.observe(Half::Arm, step(0));
        assert!(hub.rows(Half::Arm, 0).unwrap().is_empty(), "nothing before tick 0: the side holds");
        hub.observe(Half::Arm, step(1));
        assert!(hub.rows(Half::Arm, 1).unwrap().is_empty(), "no base observation yet");
        assert_eq!(hub.plans(), 0);
        hub.observe(Half::Base, step(0));
        for t in 2..20 {
            hub.observe(Half::Arm, step(t));
        }
        let err = hub.rows(Half::Arm, 19).unwrap_err().to_string();
        assert!(err.contains("the base side's newest observation is 19 ticks older"), "{err}");
    }

    #[test]
    fn a_window_at_the_start_is_padded_with_its_first_observation() {
        let (hub, _) = hub();
        hub.observe(Half::Arm, step(7));
        hub.observe(Half::Base, step(7));
        hub.observe(Half::Base, step(8));
        assert_eq!(hub.rows(Half::Base, 8).unwrap()[0], vec![7.0, 7.0, 1.0]);
    }

    #[test]
    fn a_reset_drops_the_plan_and_that_sides_history_and_a_new_episode_restarts_the_noise_once() {
        let (hub, restarts) = hub();
        for t in 0..4 {
            hub.observe(Half::Arm, step(t));
            hub.observe(Half::Base, step(t));
        }
        hub.rows(Half::Base, 3).unwrap();
        hub.reset(Half::Base, true);
        hub.reset(Half::Arm, true);
        for t in 10..12 {
            hub.observe(Half::Base, step(t));
            hub.observe(Half::Arm, step(t));
        }
        // The arm had not taken its rows of the old plan: they went with the reset.
        let arm = hub.rows(Half::Arm, 11).unwrap();
        assert_eq!(arm[0], vec![10.0, 10.0, 1.0], "only the new episode's observations");
        assert_eq!(*restarts.lock().unwrap(), 1, "both sides' new episode: one restart before the next plan");
    }
}
