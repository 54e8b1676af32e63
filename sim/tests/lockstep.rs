//! The simulator on Zenoh (`falcon_sim::bridge`): lockstep equals in-process, realtime publishes every stream at
//! its rate and drops malformed commands. Every node connects to a router on a free 127.0.0.1 port.

use std::collections::BTreeMap;
use std::net::TcpListener;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{mpsc, Arc, Mutex};
use std::time::{Duration, Instant};

use falcon_common::cli::{Runtime, Shutdown};
use falcon_common::clock::SimTime;
use falcon_common::config::{ClockSource, FalconConfig, ZenohMode};
use falcon_common::msg::{
    ArmJointCommand, ArmState, BaseCommand, BaseState, Camera, CameraFrame, ClockTick, CommandSource, EpisodeControl,
};
use falcon_common::safety::SafetyState;
use falcon_common::transport::Node;
use falcon_common::{Clock, Role};
use falcon_sim::bridge::{self, BridgeOptions, BridgeSummary, SimMode, CLOCK_START_NS, DT_NS};
use falcon_sim::episode::{run_experts, ArmSide, BASE_EVERY, POLICY_EVERY};
use falcon_sim::experts::{ArmExpert, BaseExpert};
use falcon_sim::sim::{EpisodeSpec, SimWorld, DT};
use falcon_sim::task::TaskDef;
use zenoh::Wait;

/// The two tests measure timing and load the CPU: one at a time.
static SERIAL: Mutex<()> = Mutex::new(());

fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

fn robot(test: &str) -> String {
    format!("{test}-{}", std::process::id())
}

fn router(robot: &str, port: u16) -> Node {
    let mut config = FalconConfig { robot: robot.to_string(), ..FalconConfig::default() };
    config.zenoh.mode = ZenohMode::Router;
    config.zenoh.listen = vec![format!("tcp/127.0.0.1:{port}")];
    Node::open(&config, Role::Tool, Clock::Wall).expect("opening the test router")
}

fn client(robot: &str, port: u16) -> FalconConfig {
    let mut config = FalconConfig { robot: robot.to_string(), ..FalconConfig::default() };
    config.zenoh.mode = ZenohMode::Client;
    config.zenoh.connect = vec![format!("tcp/127.0.0.1:{port}")];
    config
}

/// A controller's answers, step by step, as the privileged experts computed them in the tap.
type Answers<T> = mpsc::Receiver<(u64, T)>;

/// Runs a controller the way an agent runs on sim time: a [`Runtime`] with `[clock] source = "sim"`, watching its
/// clock; for each new tick it publishes the answer the experts computed for that step, stamped from its own
/// clock. An answer that seems lost (the tick did not move for 100 ms) is sent again.
fn controller<T: Send + 'static>(
    config: FalconConfig,
    role: Role,
    answers: Answers<Option<T>>,
    every: u64,
    stop: Arc<AtomicBool>,
    mut publish: impl FnMut(&Node, &T, u64) + Send + 'static,
) -> std::thread::JoinHandle<u64> {
    let mut config = config;
    config.clock.source = ClockSource::Sim;
    let rt = Runtime::start(config, role, Shutdown::default()).unwrap();
    std::thread::spawn(move || {
        // The whole runtime moves here: its clock subscription must live as long as the loop.
        let rt = rt;
        let clock = rt.node.clock().clone();
        let mut answered_at: Option<(u64, Instant)> = None;
        let mut cached: Option<(u64, Option<T>)> = None;
        let mut last: Option<T> = None;
        let mut sent = 0;
        while !stop.load(Ordering::Relaxed) {
            let now = clock.now_ns();
            let fresh = answered_at.is_none_or(|(t, _)| now > t);
            let resend = answered_at.is_some_and(|(t, at)| now == t && at.elapsed() > Duration::from_millis(100));
            if now < CLOCK_START_NS || !(fresh || resend) {
                std::thread::sleep(Duration::from_micros(50));
                continue;
            }
            let step = (now - CLOCK_START_NS) / DT_NS;
            if !step.is_multiple_of(every) {
                answered_at = Some((now, Instant::now()));
                continue;
            }
            // The tap sent this step's answer before the tick went out.
            while cached.as_ref().is_none_or(|(s, _)| *s < step) {
                match answers.recv_timeout(Duration::from_millis(200)) {
                    Ok(a) => cached = Some(a),
                    Err(mpsc::RecvTimeoutError::Timeout) if !stop.load(Ordering::Relaxed) => continue,
                    Err(_) => return sent,
                }
            }
            let (s, answer) = cached.take().unwrap();
            assert_eq!(s, step, "{role}: answers out of step");
            if let Some(a) = answer {
                last = Some(a);
            }
            if let Some(a) = &last {
                publish(&rt.node, a, now);
                sent += 1;
            }
            answered_at = Some((now, Instant::now()));
            // Keep the cache for a resend of the same step.
            cached = Some((s, None));
        }
        sent
    })
}

#[test]
fn bridge_lockstep_episode_equals_the_in_process_one() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    falcon_common::cli::init_logging("warn");
    let robot = robot("bridge-lockstep");
    let port = free_port();
    let _router = router(&robot, port);
    let config = client(&robot, port);
    let task = TaskDef::load("t2").unwrap();
    let seed = 3;
    let expected = run_experts(&EpisodeSpec { task: task.clone(), region: "center".into(), seed }, &config).unwrap();
    assert!(expected.success, "the t2 experts should succeed in-process: {expected:?}");

    let stop = Arc::new(AtomicBool::new(false));
    let (base_tx, base_rx) = mpsc::channel::<(u64, Option<[f32; 5]>)>();
    let (arm_tx, arm_rx) = mpsc::channel::<(u64, Option<ArmJointCommand>)>();
    let base_thread = {
        let mut seq = 0;
        let mut publisher = None;
        controller(config.clone(), Role::AgentBase, base_rx, BASE_EVERY, stop.clone(), move |node, a, now| {
            let p = publisher.get_or_insert_with(|| node.publisher::<BaseCommand>(node.keys().base_cmd()).unwrap());
            seq += 1;
            let [vx, vy, wz, pitch, height] = *a;
            let cmd = BaseCommand { seq, stamp_ns: now, source: CommandSource::Policy, vx, vy, wz, pitch, height };
            p.put(&cmd).unwrap();
        })
    };
    let arm_thread = {
        let mut publisher = None;
        controller(config.clone(), Role::AgentArm, arm_rx, 1, stop.clone(), move |node, cmd, now| {
            let p = publisher
                .get_or_insert_with(|| node.publisher::<ArmJointCommand>(node.keys().arm_joint_cmd()).unwrap());
            p.put(&ArmJointCommand { stamp_ns: now, ..*cmd }).unwrap();
        })
    };

    // The sim: its own node on sim time; the tap computes the experts' commands from the privileged world
    // exactly as `run_experts` does, and hands them to the controllers, which send them back over Zenoh.
    let sim = {
        let config = config.clone();
        let task = task.clone();
        std::thread::spawn(move || -> (BridgeSummary, u64) {
            let node = Node::open(&config, Role::Simulator, Clock::Sim(SimTime::default())).unwrap();
            let mut options = BridgeOptions::new(task, SimMode::Lockstep);
            options.seed = seed;
            // Small frames: the cameras go out in lockstep too, but they do not change the world.
            options.image_size = 32;
            options.answer_timeout = Duration::from_secs(5);
            let mut base = BaseExpert::new();
            let mut arm = ArmExpert::new();
            let mut side: Option<ArmSide> = None;
            let mut tap = |world: &SimWorld, tick: &ClockTick| {
                assert_eq!(world.steps, tick.step, "one episode: the global step is the world's");
                let side = side.get_or_insert_with(|| ArmSide::new(&config, world).unwrap());
                let a_quad = world.steps.is_multiple_of(BASE_EVERY).then(|| base.act(world));
                if world.steps.is_multiple_of(POLICY_EVERY) {
                    if let Some(target) = arm.act(world) {
                        side.set_goal(&target);
                    }
                }
                let joints = side.driver.step(SafetyState::Running, DT, 0).map(|sp| side.joints.step(&sp));
                if a_quad.is_some() {
                    base_tx.send((tick.step, a_quad)).unwrap();
                }
                arm_tx.send((tick.step, joints)).unwrap();
            };
            let summary = bridge::run(&node, &config, &options, &Shutdown::default(), Some(&mut tap)).unwrap();
            let ik_failures = side.map_or(0, |s| s.joints.ik_failures);
            (summary, ik_failures)
        })
    };
    let (summary, ik_failures) = sim.join().unwrap();
    stop.store(true, Ordering::Relaxed);
    let base_sent = base_thread.join().unwrap();
    let arm_sent = arm_thread.join().unwrap();

    assert_eq!(summary.lockstep_timeouts, 0, "{summary:?}");
    assert_eq!(summary.reports.len(), 1);
    let got = &summary.reports[0];
    eprintln!("in-process: {expected:?}\nlockstep:   {got:?}\n{summary:?} base sent {base_sent} arm sent {arm_sent}");
    assert_eq!(got.success, expected.success);
    assert_eq!(got.reason, expected.reason);
    assert_eq!(got.stages, expected.stages, "stage results (and their times) differ");
    assert_eq!(got.duration_s, expected.duration_s);
    assert_eq!(got.tcp_at_end, expected.tcp_at_end, "the arm ended elsewhere");
    assert_eq!(got.toy_at_end, expected.toy_at_end, "the toy ended elsewhere");
    assert_eq!(ik_failures, expected.ik_failures);
    assert_eq!(summary.steps, (expected.duration_s / DT).round() as u64);
    assert_eq!(summary.base_cmd_missing_steps, 0, "every step had a fresh base command");
    assert!(summary.base_cmds >= summary.steps / BASE_EVERY, "{summary:?}");
    assert!(summary.arm_cmds >= summary.steps, "{summary:?}");
    // One tick per step (re-sent ticks are not counted).
    assert_eq!(summary.published.get(&format!("falcon/{robot}/clock")).copied(), Some(summary.steps));
}

#[test]
fn bridge_realtime_publishes_every_stream_at_its_rate_and_drops_malformed_commands() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let robot = robot("bridge-realtime");
    let port = free_port();
    let observer = router(&robot, port);
    let keys = observer.keys().clone();
    let config = client(&robot, port);

    let counts: Arc<Mutex<BTreeMap<String, u64>>> = Arc::default();
    let count = |name: &str| {
        let counts = counts.clone();
        let name = name.to_string();
        move || *counts.lock().unwrap().entry(name.clone()).or_insert(0) += 1
    };
    let mut subs = Vec::new();
    let c = count("arm/state");
    subs.push(observer.subscribe(keys.arm_state(), move |_: ArmState| c()).unwrap());
    let c = count("base/state");
    subs.push(observer.subscribe(keys.base_state(), move |_: BaseState| c()).unwrap());
    for camera in Camera::ALL {
        let c = count(camera.name());
        subs.push(
            observer
                .subscribe(keys.camera(camera), move |f: CameraFrame| {
                    assert_eq!((f.camera, f.width, f.height), (camera, 96, 96));
                    c()
                })
                .unwrap(),
        );
    }
    let c = count("clock");
    subs.push(observer.subscribe(keys.clock(), move |_: ClockTick| c()).unwrap());
    let episodes: Arc<Mutex<Vec<EpisodeControl>>> = Arc::default();
    let e = episodes.clone();
    subs.push(observer.subscribe(keys.episode(), move |m: EpisodeControl| e.lock().unwrap().push(m)).unwrap());

    let shutdown = Shutdown::default();
    let sim = {
        let config = config.clone();
        let shutdown = shutdown.clone();
        std::thread::spawn(move || {
            let node = Node::open(&config, Role::Simulator, Clock::Wall).unwrap();
            let mut options = BridgeOptions::new(TaskDef::load("t2").unwrap(), SimMode::Realtime);
            options.seed = 5;
            options.startup_grace = Duration::from_millis(500);
            bridge::run(&node, &config, &options, &shutdown, None).unwrap()
        })
    };
    let started = Instant::now();
    while !episodes.lock().unwrap().iter().any(|m| matches!(m, EpisodeControl::Start { .. })) {
        assert!(started.elapsed() < Duration::from_secs(10), "no Start on the episode key");
        std::thread::sleep(Duration::from_millis(5));
    }
    let before = counts.lock().unwrap().clone();
    let t0 = Instant::now();

    // Garbage on base/cmd: counted and dropped by the sim, never applied.
    let garbage = 25u64;
    for i in 0..garbage {
        let bytes: Vec<u8> = (0..(i as u8 % 7 + 1) * 3).map(|b| b.wrapping_mul(37).wrapping_add(i as u8)).collect();
        observer.session().put(keys.base_cmd(), bytes).wait().unwrap();
        std::thread::sleep(Duration::from_millis(20));
    }
    std::thread::sleep(Duration::from_secs(2).saturating_sub(t0.elapsed()));
    let after = counts.lock().unwrap().clone();
    let window = t0.elapsed().as_secs_f64();
    let report = observer
        .query_introspection(Duration::from_secs(2))
        .unwrap()
        .into_iter()
        .find(|r| r.role == Role::Simulator.name())
        .expect("the sim answers introspection");
    shutdown.request();
    let summary = sim.join().unwrap();
    eprintln!("over {window:.2} s: before {before:?} after {after:?}\n{summary:?}");

    let n = |name: &str| after.get(name).copied().unwrap_or(0) - before.get(name).copied().unwrap_or(0);
    for (name, hz) in [("arm/state", 50.0), ("base/state", 50.0), ("wrist", 15.0), ("head", 15.0), ("body", 60.0)] {
        let expected = hz * window;
        let got = n(name) as f64;
        assert!(
            got >= 0.5 * expected && got <= 1.3 * expected,
            "{name}: {got} messages in {window:.2} s, expected ~{expected:.0}"
        );
    }
    assert_eq!(n("clock"), 0, "realtime publishes no clock");
    let eps = episodes.lock().unwrap().clone();
    assert!(
        matches!(&eps[0], EpisodeControl::Reset { episode_id: 0, task_id, seed: 5, region } if task_id == "t2" && region == "center"),
        "{eps:?}"
    );
    assert!(matches!(&eps[1], EpisodeControl::Start { episode_id: 0 }), "{eps:?}");

    let [received, oversized, malformed, version, invalid] =
        report.counters.get(&keys.base_cmd()).copied().expect("the sim counts base/cmd");
    assert_eq!(received, garbage, "{report:?}");
    assert_eq!(
        oversized + malformed + version + invalid,
        garbage,
        "every garbage payload is a counted drop: {report:?}"
    );
    assert!(malformed > 0, "{report:?}");
    assert_eq!(summary.base_cmds, 0, "nothing valid came in");
    assert_eq!(summary.base_cmd_missing_steps, summary.steps, "zero velocity on every step");
}
