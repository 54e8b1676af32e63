//! What the fault and soak tests need beyond the harness: an in-test sensor source whose streams can be paused
//! and whose clock can jump, a flood of hostile payloads at full speed in a fixed schedule, `/proc` sampling of a child's memory
//! and CPU, extra observer logs, and the command lines of the simulator and the recorder.

use std::collections::BTreeSet;
use std::sync::atomic::{AtomicBool, AtomicI64, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use falcon_common::codec::{DropReason, MessageKind, HEADER_LEN, SCHEMA_VERSION};
use falcon_common::config::{FalconConfig, ZenohMode};
use falcon_common::msg::{ArmState, BaseState, Camera, CameraFrame, ClockTick, CommandSource, Latent};
use falcon_common::transport::Node;
use falcon_common::{Clock, Role, WireMessage};
use zenoh::qos::CongestionControl;
use zenoh::Wait;

use crate::harness::{first_after, wait_for, Cluster, Proc};
use crate::rig;

// ---------------------------------------------------------------------------------------------------------
// Process sampling

/// Resident memory and CPU time used so far by one process, from `/proc`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ProcSample {
    pub rss_mb: f64,
    /// User + system CPU seconds since the process started.
    pub cpu_s: f64,
}

fn clock_ticks_per_second() -> f64 {
    std::process::Command::new("getconf")
        .arg("CLK_TCK")
        .output()
        .ok()
        .and_then(|o| String::from_utf8_lossy(&o.stdout).trim().parse().ok())
        .unwrap_or(100.0)
}

/// Samples `pid`; None once the process is gone.
pub fn sample(pid: u32) -> Option<ProcSample> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let rss_kb: f64 = status.lines().find_map(|l| l.strip_prefix("VmRSS:"))?.split_whitespace().next()?.parse().ok()?;
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // Fields after the command name (which may hold spaces) start at ')'; utime and stime are fields 14 and 15.
    let rest = &stat[stat.rfind(')')? + 2..];
    let fields: Vec<&str> = rest.split_whitespace().collect();
    let (utime, stime): (f64, f64) = (fields.get(11)?.parse().ok()?, fields.get(12)?.parse().ok()?);
    Some(ProcSample { rss_mb: rss_kb / 1024.0, cpu_s: (utime + stime) / clock_ticks_per_second() })
}

/// Samples a child, panicking with its log when it has died.
pub fn sample_proc(p: &mut Proc) -> ProcSample {
    assert!(p.is_running(), "{} died:\n{}", p.name, p.log_tail());
    sample(p.pid()).unwrap_or_else(|| panic!("cannot read /proc of {}", p.name))
}

// ---------------------------------------------------------------------------------------------------------
// An in-test sensor (and z_t) source with knobs

/// What the source publishes.
#[derive(Debug, Clone)]
pub struct SourceOptions {
    /// Stand-in `z_t` at this rate (it can be switched off and on later).
    pub latent_hz: Option<f64>,
    /// Publish simulated time on `clock` (100 Hz) and stamp everything with it, like the lockstep simulator.
    pub sim_clock: bool,
    pub image_side: u32,
}

impl Default for SourceOptions {
    fn default() -> Self {
        Self { latent_hz: None, sim_clock: false, image_side: 32 }
    }
}

/// Simulated time at which a [`SourceOptions::sim_clock`] source starts.
pub const SIM_START_NS: u64 = 100_000_000_000;

#[derive(Default)]
struct Knobs {
    latent_on: AtomicBool,
    paused: Mutex<BTreeSet<&'static str>>,
    /// Added to every stamp (and to simulated time): a sender's clock that jumped.
    offset_ns: AtomicI64,
    stop: AtomicBool,
}

/// Cameras at 15/60/15 Hz, both states at 50 Hz and optionally `z_t`, from a thread of the test process, until
/// dropped. Unlike the rig binary its streams can be paused and resumed and its clock can jump.
pub struct SensorSource {
    knobs: Arc<Knobs>,
    thread: Option<JoinHandle<anyhow::Result<()>>>,
}

struct Every {
    period: Duration,
    next: Instant,
}

impl Every {
    fn hz(hz: f64) -> Self {
        Self { period: Duration::from_secs_f64(1.0 / hz), next: Instant::now() }
    }
    fn due(&mut self, now: Instant) -> bool {
        if now < self.next {
            return false;
        }
        self.next = (self.next + self.period).max(now);
        true
    }
}

/// A client node of the cluster's router, for sources and floods living in the test process.
pub fn client_node(c: &Cluster) -> Node {
    let mut config = FalconConfig { robot: c.robot.clone(), ..FalconConfig::default() };
    config.zenoh.mode = ZenohMode::Client;
    config.zenoh.connect = vec![c.endpoint()];
    Node::open(&config, Role::Tool, Clock::Wall).expect("opening an in-test client node")
}

impl SensorSource {
    pub fn start(c: &Cluster, options: SourceOptions) -> Self {
        let knobs = Arc::new(Knobs::default());
        knobs.latent_on.store(options.latent_hz.is_some(), Ordering::SeqCst);
        let node = client_node(c);
        let thread = {
            let knobs = knobs.clone();
            std::thread::spawn(move || publish_loop(&node, &options, &knobs))
        };
        Self { knobs, thread: Some(thread) }
    }

    pub fn pause(&self, camera: Camera) {
        self.knobs.paused.lock().unwrap().insert(camera.name());
    }

    pub fn resume(&self, camera: Camera) {
        self.knobs.paused.lock().unwrap().remove(camera.name());
    }

    pub fn set_latent(&self, on: bool) {
        self.knobs.latent_on.store(on, Ordering::SeqCst);
    }

    /// Makes the source's clock jump by `delta_ns` (forward when positive).
    pub fn jump_clock(&self, delta_ns: i64) {
        self.knobs.offset_ns.fetch_add(delta_ns, Ordering::SeqCst);
    }
}

impl Drop for SensorSource {
    fn drop(&mut self) {
        self.knobs.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            match t.join() {
                Ok(Err(e)) if !std::thread::panicking() => panic!("sensor source failed: {e:#}"),
                _ => {}
            }
        }
    }
}

fn publish_loop(node: &Node, options: &SourceOptions, knobs: &Knobs) -> anyhow::Result<()> {
    let keys = node.keys().clone();
    let mut cams = Vec::new();
    for camera in Camera::ALL {
        let hz = if camera == Camera::Body { 60.0 } else { 15.0 };
        cams.push((camera, node.publisher::<CameraFrame>(keys.camera(camera))?, Every::hz(hz)));
    }
    let arm = node.publisher::<ArmState>(keys.arm_state())?;
    let base = node.publisher::<BaseState>(keys.base_state())?;
    let latent = node.publisher::<Latent>(keys.latent())?;
    let clock = node.publisher::<ClockTick>(keys.clock())?;
    let mut states = Every::hz(50.0);
    let mut ticks = Every::hz(100.0);
    let mut z = Every::hz(options.latent_hz.unwrap_or(1.0));
    let started = Instant::now();
    let mut seq = 0u64;
    while !knobs.stop.load(Ordering::SeqCst) {
        let now = Instant::now();
        let offset = knobs.offset_ns.load(Ordering::SeqCst);
        let base_ns = if options.sim_clock {
            SIM_START_NS + started.elapsed().as_nanos() as u64
        } else {
            falcon_common::clock::wall_ns()
        };
        let stamp = base_ns.saturating_add_signed(offset);
        seq += 1;
        if options.sim_clock && ticks.due(now) {
            clock.put(&ClockTick { sim_time_ns: stamp, step: seq })?;
        }
        for (camera, publisher, every) in cams.iter_mut() {
            if every.due(now) && !knobs.paused.lock().unwrap().contains(camera.name()) {
                publisher.put(&rig::camera_frame(*camera, seq, stamp, options.image_side))?;
            }
        }
        if states.due(now) {
            arm.put(&rig::arm_state(seq, stamp))?;
            base.put(&rig::base_state(seq, stamp))?;
        }
        if z.due(now) && knobs.latent_on.load(Ordering::SeqCst) {
            latent.put(&rig::latent(seq, stamp))?;
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------------------------
// Flood

/// The classes a receiver counts refused payloads under, in the order of its introspection counters after
/// `received`.
pub const DROP_CLASSES: [DropReason; 4] =
    [DropReason::Oversized, DropReason::Malformed, DropReason::Version, DropReason::Invalid];

/// Camera-sized oversized blobs (8 MiB) go out on every this many rounds only, so loopback carries the rest at
/// full speed too.
pub const BIG_BLOB_EVERY: u64 = 100;

/// What a flood sent: in total, and per key the payloads of each class of [`DROP_CLASSES`].
#[derive(Debug, Clone, Default)]
pub struct FloodStats {
    pub sent: u64,
    pub oversized: u64,
    pub bytes: u64,
    pub secs: f64,
    pub per_key: std::collections::BTreeMap<String, [u64; 4]>,
}

/// One hostile payload and the class its receiver must count it under.
#[derive(Debug, Clone)]
pub struct Hostile {
    pub name: &'static str,
    pub bytes: Vec<u8>,
    pub class: DropReason,
}

/// A float no valid sample holds elsewhere: its bytes are found and overwritten with NaN.
const MARKER: f32 = 1234.5678;
/// Text no valid sample holds elsewhere: its first byte is overwritten with a control character.
const MARKER_TEXT: &str = "MARKER-TEXT";

/// `msg` encoded with the one occurrence of `marker` (after the header) replaced by `bad`: a payload that
/// decodes but fails validation.
fn with_bad_value<T: WireMessage>(msg: &T, marker: &[u8], bad: &[u8]) -> Vec<u8> {
    let mut bytes = falcon_common::encode(msg).expect("the flood's samples are valid");
    let at: Vec<usize> =
        (HEADER_LEN..=bytes.len() - marker.len()).filter(|&i| bytes[i..i + marker.len()] == *marker).collect();
    assert_eq!(at.len(), 1, "{:?}: the marker {marker:?} must occur once in the encoding, found at {at:?}", T::KIND);
    bytes[at[0]..at[0] + marker.len()].copy_from_slice(bad);
    bytes
}

fn nan_for_marker<T: WireMessage>(msg: &T) -> Vec<u8> {
    with_bad_value(msg, &MARKER.to_le_bytes(), &f32::NAN.to_le_bytes())
}

fn control_char_for_marker<T: WireMessage>(msg: &T) -> Vec<u8> {
    with_bad_value(msg, &MARKER_TEXT.as_bytes()[..1], b"\x07")
}

/// A valid encoded message of `kind`, and one that decodes but is refused by validation (none for the clock,
/// whose every value is valid).
fn valid_and_invalid(kind: MessageKind) -> (Vec<u8>, Option<Vec<u8>>) {
    use falcon_common::msg::*;
    fn enc<T: WireMessage>(m: &T) -> Vec<u8> {
        falcon_common::encode(m).expect("the flood's samples are valid")
    }
    let pose = Pose { position: [MARKER, 0.0, 0.2], orientation: [0.0, 0.0, 0.0, 1.0] };
    match kind {
        MessageKind::Latent => {
            let mut z = rig::latent(1, 1);
            z.h[0] = MARKER;
            (enc(&z), Some(nan_for_marker(&z)))
        }
        MessageKind::CameraFrame => {
            // 200 x 1: the width is the only byte 200 in the encoding; width 0 is refused.
            let f =
                CameraFrame { camera: Camera::Wrist, seq: 1, stamp_ns: 1, width: 200, height: 1, rgb8: vec![7; 600] };
            (enc(&f), Some(with_bad_value(&f, &[200], &[0])))
        }
        MessageKind::ArmState => {
            let s = ArmState { gripper: MARKER, ..rig::arm_state(1, 1) };
            (enc(&s), Some(nan_for_marker(&s)))
        }
        MessageKind::BaseState => {
            let s = BaseState { height: MARKER, ..rig::base_state(1, 1) };
            (enc(&s), Some(nan_for_marker(&s)))
        }
        MessageKind::BaseCommand => {
            let c = BaseCommand {
                seq: 1,
                stamp_ns: 1,
                source: CommandSource::Policy,
                vx: MARKER,
                vy: 0.0,
                wz: 0.0,
                pitch: 0.0,
                height: 0.3,
            };
            (enc(&c), Some(nan_for_marker(&c)))
        }
        MessageKind::ArmTarget => {
            let t = ArmTarget { seq: 1, stamp_ns: 1, source: CommandSource::Policy, pose, gripper: 0.0 };
            (enc(&t), Some(nan_for_marker(&t)))
        }
        MessageKind::ArmJointCommand => {
            let c = ArmJointCommand { seq: 1, stamp_ns: 1, positions: [0.0; ARM_JOINTS], gripper: MARKER };
            (enc(&c), Some(nan_for_marker(&c)))
        }
        MessageKind::LegJointCommand => {
            let c = LegJointCommand { seq: 1, stamp_ns: 1, positions: [0.0; LEG_JOINTS], kp: MARKER, kd: 1.0 };
            (enc(&c), Some(nan_for_marker(&c)))
        }
        MessageKind::EStop => {
            let e = EStop { stamp_ns: 1, engaged: false, source: MARKER_TEXT.into(), reason: "flood".into() };
            (enc(&e), Some(control_char_for_marker(&e)))
        }
        MessageKind::Episode => {
            let e = EpisodeControl::Stop { episode_id: 1, reason: MARKER_TEXT.into() };
            (enc(&e), Some(control_char_for_marker(&e)))
        }
        MessageKind::Clock => (enc(&ClockTick { sim_time_ns: 1, step: 1 }), None),
        MessageKind::OperatorInput => {
            let o = OperatorInput {
                session: 1,
                seq: 1,
                stamp_ns: 1,
                engaged: false,
                events: vec![OperatorEvent::Set(MARKER_TEXT.into(), 0.0)],
            };
            (enc(&o), Some(control_char_for_marker(&o)))
        }
        MessageKind::SideStatus => {
            let s = SideStatus {
                seq: 1,
                stamp_ns: 1,
                control: ControlHolder::Policy,
                holding: false,
                reasons: vec![],
                command: vec![MARKER],
                command_source: None,
                latent_age_ms: None,
                phase: None,
                progress: None,
                switches: 0,
                operator_alive: false,
            };
            (enc(&s), Some(nan_for_marker(&s)))
        }
    }
}

/// The largest payload a receiver of `kind` accepts.
fn max_bytes(kind: MessageKind) -> usize {
    use falcon_common::msg::*;
    match kind {
        MessageKind::Latent => Latent::MAX_BYTES,
        MessageKind::CameraFrame => CameraFrame::MAX_BYTES,
        MessageKind::ArmState => ArmState::MAX_BYTES,
        MessageKind::BaseState => BaseState::MAX_BYTES,
        MessageKind::BaseCommand => BaseCommand::MAX_BYTES,
        MessageKind::ArmTarget => ArmTarget::MAX_BYTES,
        MessageKind::ArmJointCommand => ArmJointCommand::MAX_BYTES,
        MessageKind::LegJointCommand => LegJointCommand::MAX_BYTES,
        MessageKind::EStop => EStop::MAX_BYTES,
        MessageKind::Episode => EpisodeControl::MAX_BYTES,
        MessageKind::Clock => ClockTick::MAX_BYTES,
        MessageKind::OperatorInput => OperatorInput::MAX_BYTES,
        MessageKind::SideStatus => SideStatus::MAX_BYTES,
    }
}

/// What a receiver of `kind` makes of `bytes`: `None` when it accepts them.
fn drop_reason(kind: MessageKind, bytes: &[u8]) -> Option<DropReason> {
    use falcon_common::codec::decode;
    use falcon_common::msg::*;
    let result = match kind {
        MessageKind::Latent => decode::<Latent>(bytes).map(drop),
        MessageKind::CameraFrame => decode::<CameraFrame>(bytes).map(drop),
        MessageKind::ArmState => decode::<ArmState>(bytes).map(drop),
        MessageKind::BaseState => decode::<BaseState>(bytes).map(drop),
        MessageKind::BaseCommand => decode::<BaseCommand>(bytes).map(drop),
        MessageKind::ArmTarget => decode::<ArmTarget>(bytes).map(drop),
        MessageKind::ArmJointCommand => decode::<ArmJointCommand>(bytes).map(drop),
        MessageKind::LegJointCommand => decode::<LegJointCommand>(bytes).map(drop),
        MessageKind::EStop => decode::<EStop>(bytes).map(drop),
        MessageKind::Episode => decode::<EpisodeControl>(bytes).map(drop),
        MessageKind::Clock => decode::<ClockTick>(bytes).map(drop),
        MessageKind::OperatorInput => decode::<OperatorInput>(bytes).map(drop),
        MessageKind::SideStatus => decode::<SideStatus>(bytes).map(drop),
    };
    result.err().map(|e| e.drop_reason())
}

/// Every hostile payload a key carrying `kind` gets each round, in a fixed order: one byte oversized, bad magic,
/// a header cut short, a body cut short, trailing bytes, another kind's header, the next schema version, and a
/// value that fails validation. Each is checked against the real decoder here, so the class a receiver must
/// count it under is known, not assumed.
pub fn hostile_payloads(kind: MessageKind) -> Vec<Hostile> {
    let (valid, invalid) = valid_and_invalid(kind);
    let edit = |f: &dyn Fn(&mut Vec<u8>)| {
        let mut b = valid.clone();
        f(&mut b);
        b
    };
    let mut oversized = vec![0x5A; max_bytes(kind) + 1];
    oversized[..HEADER_LEN].copy_from_slice(&valid[..HEADER_LEN]);
    let other_kind = if kind == MessageKind::Latent { MessageKind::CameraFrame } else { MessageKind::Latent };
    let mut payloads = vec![
        Hostile { name: "oversized", bytes: oversized, class: DropReason::Oversized },
        Hostile { name: "bad magic", bytes: edit(&|b| b[..2].copy_from_slice(b"XX")), class: DropReason::Malformed },
        Hostile { name: "short header", bytes: valid[..HEADER_LEN - 2].to_vec(), class: DropReason::Malformed },
        Hostile { name: "short body", bytes: valid[..valid.len() - 1].to_vec(), class: DropReason::Malformed },
        Hostile {
            name: "trailing bytes",
            bytes: edit(&|b| b.extend_from_slice(&[0, 1, 2])),
            class: DropReason::Malformed,
        },
        Hostile { name: "wrong kind", bytes: edit(&|b| b[4] = other_kind as u8), class: DropReason::Malformed },
        Hostile {
            name: "wrong version",
            bytes: edit(&|b| b[2..4].copy_from_slice(&(SCHEMA_VERSION + 1).to_le_bytes())),
            class: DropReason::Version,
        },
    ];
    if let Some(bytes) = invalid {
        payloads.push(Hostile { name: "invalid value", bytes, class: DropReason::Invalid });
    }
    assert_eq!(drop_reason(kind, &valid), None, "{kind:?}: the flood's valid sample is refused");
    for p in &payloads {
        let got = drop_reason(kind, &p.bytes);
        assert_eq!(got, Some(p.class), "{kind:?} payload `{}` is counted as {got:?}, not {:?}", p.name, p.class);
    }
    payloads
}

/// Publishes every payload of [`hostile_payloads`] on every key in `keys`, `rounds` times, back to back with no
/// pause (camera-sized oversized blobs on every [`BIG_BLOB_EVERY`]-th round, the first included). The
/// publishers block rather than drop when the link is full, so every payload reaches every subscriber however
/// fast the machine is: each key gets exactly the counts in [`FloodStats::per_key`].
pub fn flood(c: &Cluster, keys: &[String], rounds: u64) -> anyhow::Result<FloodStats> {
    let node = client_node(c);
    let mut stats = FloodStats::default();
    let targets = keys
        .iter()
        .map(|k| {
            let kind = c
                .observer
                .node
                .keys()
                .kind_of(k)
                .ok_or_else(|| anyhow::anyhow!("{k}: no message kind for this key"))?;
            let publisher = node
                .session()
                .declare_publisher(k.clone())
                .congestion_control(CongestionControl::Block)
                .wait()
                .map_err(|e| anyhow::anyhow!("{k}: {e}"))?;
            stats.per_key.insert(k.clone(), [0; 4]);
            Ok((k, publisher, hostile_payloads(kind)))
        })
        .collect::<anyhow::Result<Vec<_>>>()?;
    let start = Instant::now();
    for round in 0..rounds {
        for (key, publisher, payloads) in &targets {
            for p in payloads {
                if p.bytes.len() > (1 << 20) && round % BIG_BLOB_EVERY != 0 {
                    continue;
                }
                publisher.put(p.bytes.clone()).wait().map_err(|e| anyhow::anyhow!("{key}: {e}"))?;
                stats.sent += 1;
                stats.bytes += p.bytes.len() as u64;
                stats.oversized += u64::from(p.class == DropReason::Oversized);
                let class = DROP_CLASSES.iter().position(|c| *c == p.class).expect("a drop class");
                stats.per_key.get_mut(*key).expect("declared above")[class] += 1;
            }
        }
    }
    stats.secs = start.elapsed().as_secs_f64();
    Ok(stats)
}

// ---------------------------------------------------------------------------------------------------------
// Observing more keys, and the other programs' command lines

/// Arrivals on one key with their local times.
pub type Log<T> = Arc<Mutex<Vec<(Instant, T)>>>;

/// Logs every valid message on `key` seen by the cluster's router node; keep the returned subscription.
pub fn watch<T: WireMessage>(c: &Cluster, key: String) -> (Log<T>, falcon_common::transport::Subscription) {
    let log: Log<T> = Arc::default();
    let writer = log.clone();
    let sub = c.observer.node.subscribe(key, move |m: T| writer.lock().unwrap().push((Instant::now(), m))).unwrap();
    (log, sub)
}

/// Messages of `log` that arrived in `[from, to)`.
pub fn between<T: Clone>(log: &Log<T>, from: Instant, to: Instant) -> Vec<T> {
    log.lock().unwrap().iter().filter(|(t, _)| *t >= from && *t < to).map(|(_, m)| m.clone()).collect()
}

/// `falcon-sim run` in realtime for one task, small images, `episodes` episodes.
pub fn spawn_sim(c: &mut Cluster, episodes: u64, image_side: u32) -> Proc {
    let (episodes, side) = (episodes.to_string(), image_side.to_string());
    c.spawn(
        "falcon-sim",
        &["run", "--task", "t1", "--mode", "realtime", "--episodes", &episodes, "--image-size", &side],
    )
}

/// `falcon record --out DIR`.
pub fn spawn_recorder(c: &mut Cluster, out: &std::path::Path) -> Proc {
    let out = out.display().to_string();
    c.spawn("falcon", &["record", "--out", &out])
}

/// The named program's introspection status field, when it answers.
pub fn status_field(c: &Cluster, role: Role, field: &str) -> Option<serde_json::Value> {
    c.observer.report(role).map(|r| r.status[field].clone())
}

// ---------------------------------------------------------------------------------------------------------
// What the drivers are doing, as the router sees it

/// Default z_t (and camera) timeout, 300 ms, plus 100 ms for delivery and the driver's tick.
pub const SAFE_STOP_BUDGET: Duration = Duration::from_millis(400);

pub const ARM: &str = "test-agent-arm";
pub const BASE: &str = "test-agent-base";
pub const COORD: &str = "test-coordinator";

/// Both agents with constant policy doubles (base vx=0.2, wz=0.1), plus `extra` arguments for each.
pub fn spawn_agents(c: &mut Cluster, extra: &[&str]) -> (Proc, Proc) {
    let arm = c.spawn(ARM, &[&["--policy-double", "x=0.35,z=0.28"], extra].concat());
    let base = spawn_base(c, extra);
    (arm, base)
}

pub fn spawn_base(c: &mut Cluster, extra: &[&str]) -> Proc {
    c.spawn(BASE, &[&["--policy-double", "vx=0.2,wz=0.1"], extra].concat())
}

pub fn spawn_coordinator(c: &mut Cluster) -> Proc {
    c.spawn(COORD, &["--encoder-double", "phases=4"])
}

/// First policy-driven base command after `since`.
pub fn base_driving(c: &Cluster, since: Instant) -> Option<Instant> {
    first_after(&c.observer.base_cmds, since, |m| m.source == CommandSource::Policy && (m.vx - 0.2).abs() < 1e-6)
        .map(|(t, _)| t)
}

pub fn arm_driving(c: &Cluster, since: Instant) -> Option<Instant> {
    first_after(&c.observer.arm_targets, since, |m| m.source == CommandSource::Policy).map(|(t, _)| t)
}

/// First zero-velocity safety hold of the base after `since`.
pub fn base_holding(c: &Cluster, since: Instant) -> Option<Instant> {
    first_after(&c.observer.base_cmds, since, |m| {
        m.source == CommandSource::SafetyHold && m.vx == 0.0 && m.vy == 0.0 && m.wz == 0.0
    })
    .map(|(t, _)| t)
}

pub fn arm_holding(c: &Cluster, since: Instant) -> Option<Instant> {
    first_after(&c.observer.arm_targets, since, |m| m.source == CommandSource::SafetyHold).map(|(t, _)| t)
}

pub fn both_driving(c: &Cluster, since: Instant, timeout: Duration) -> bool {
    wait_for(timeout, || Some(()).filter(|_| base_driving(c, since).is_some() && arm_driving(c, since).is_some()))
        .is_some()
}

/// Waits for both agents to hold after `since`; returns how long each took. Panics past `timeout`.
pub fn both_hold_within(c: &Cluster, since: Instant, timeout: Duration) -> (Duration, Duration) {
    let base = wait_for(timeout, || base_holding(c, since)).expect("the base never held");
    let arm = wait_for(timeout, || arm_holding(c, since)).expect("the arm never held");
    (base - since, arm - since)
}

/// How long each agent took, on the robot's clock (the simulator's in a simulated run), from the last `z_t`
/// published before `since` to its first hold after `since`. With a simulated clock this is what the safety
/// timeout promises: it does not grow when a loaded host runs the simulator slower than real time, as the
/// wall-clock reaction does.
pub fn hold_after_last_latent_on_robot_clock(c: &Cluster, since: Instant) -> (Duration, Duration) {
    let last_latent =
        c.observer.latents.lock().unwrap().iter().rev().find(|(t, _)| *t < since).map(|(_, z)| z.stamp_ns);
    let last_latent = last_latent.expect("no z_t was seen before the event");
    let base = first_after(&c.observer.base_cmds, since, |m| m.source == CommandSource::SafetyHold).expect("base held");
    let arm = first_after(&c.observer.arm_targets, since, |m| m.source == CommandSource::SafetyHold).expect("arm held");
    let after = |stamp: u64| Duration::from_nanos(stamp.saturating_sub(last_latent));
    (after(base.1.stamp_ns), after(arm.1.stamp_ns))
}

/// Deletes a directory (recordings) however the test ends.
pub struct RemoveOnDrop(pub std::path::PathBuf);

impl Drop for RemoveOnDrop {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}
