//! The programs on separate "hosts": one Linux network namespace each, joined by veth pairs to the robot's
//! namespace, which runs the Zenoh router (the `workstation-robot` deployment profile, with its json5 files).
//!
//! ```text
//!   sensors (rig) ──veth── ┐
//!   workstation (coordinator ─ relay) ──veth── robot (router) ──veth── arm (agent-arm)
//!                                                 └──veth── base (agent-base) ── observer's socket
//! ```
//!
//! The coordinator reaches the router through a user-space relay inside its own namespace (see
//! `falcon_tests::relay`), so the test can add delay and loss to the workstation's link, and pull its veth.
//! The test's observer is a Zenoh client in the test process whose socket is opened inside the base agent's
//! namespace, so what it receives crossed the same links as what the base agent receives.
//!
//! Where namespaces cannot be created (not root, no `ip`, EPERM) each test prints a loud SKIPPED line and
//! passes, except under `CI=true`, where it fails: CI must run it.

use std::net::{SocketAddr, TcpStream};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use falcon_common::clock::wall_ns;
use falcon_common::config::{FalconConfig, ZenohMode};
use falcon_common::msg::{ArmTarget, BaseCommand, CommandSource, Latent};
use falcon_common::transport::{Node, Subscription};
use falcon_common::{Clock, Role};
use falcon_tests::harness::{binary, robot_name, spawn_logged, wait_for, Proc};
use falcon_tests::netns::{in_netns, lab_or_skip, Lab, Link};
use falcon_tests::relay::{Impairment, Relay, Side};

const PORT: u16 = 7447;
/// safety.latent_timeout_ms (the default) plus generous slack for a loaded two-core machine.
const SAFE_STOP_BOUND: Duration = Duration::from_millis(300 + 700);
/// The coordinator publishes z_t at 10 Hz (`rates.latent_hz`); docs/deployment.md claims it arrives at that
/// rate over direct links and with 20 ms added delay.
const MIN_LATENT_HZ: f64 = 9.5;
/// Long enough for ~50 z_t: one late or missing message moves the rate by 2 %, not 10 %.
const RATE_WINDOW_S: f64 = 5.0;

type Log<T> = Arc<Mutex<Vec<(Instant, T)>>>;

fn profile(file: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/profiles/workstation-robot").join(file)
}

/// One z_t as the observer received it.
#[derive(Debug, Clone, Copy)]
struct Arrival {
    seq: u64,
    /// The coordinator's clock when it took the observation (the namespaces share one clock).
    stamp_ns: u64,
    /// Receipt wall time - stamp.
    latency_ms: f64,
}

/// What the observer sees: the drivers' outputs and every z_t with its latency.
struct Observer {
    node: Node,
    base: Log<BaseCommand>,
    arm: Log<ArmTarget>,
    latents: Log<Arrival>,
    _subs: Vec<Subscription>,
}

impl Observer {
    fn open(config: &FalconConfig) -> Observer {
        let node = Node::open(config, Role::Tool, Clock::Wall).expect("observer session");
        let keys = node.keys().clone();
        let (base, arm, latents): (Log<BaseCommand>, Log<ArmTarget>, Log<Arrival>) = Default::default();
        let (b, a, l) = (base.clone(), arm.clone(), latents.clone());
        let subs = vec![
            node.subscribe(keys.base_cmd(), move |m: BaseCommand| b.lock().unwrap().push((Instant::now(), m))).unwrap(),
            node.subscribe(keys.arm_target(), move |m: ArmTarget| a.lock().unwrap().push((Instant::now(), m))).unwrap(),
            node.subscribe(keys.latent(), move |z: Latent| {
                let latency_ms = wall_ns().saturating_sub(z.stamp_ns) as f64 / 1e6;
                l.lock().unwrap().push((Instant::now(), Arrival { seq: z.seq, stamp_ns: z.stamp_ns, latency_ms }));
            })
            .unwrap(),
        ];
        Observer { node, base, arm, latents, _subs: subs }
    }

    fn base_driving(&self, since: Instant) -> bool {
        self.base.lock().unwrap().iter().any(|(t, m)| *t >= since && m.source == CommandSource::Policy)
    }

    fn arm_driving(&self, since: Instant) -> bool {
        self.arm.lock().unwrap().iter().any(|(t, m)| *t >= since && m.source == CommandSource::Policy)
    }

    fn base_held_at(&self, since: Instant) -> Option<Instant> {
        let log = self.base.lock().unwrap();
        log.iter().find(|(t, m)| *t >= since && m.source == CommandSource::SafetyHold && m.vx == 0.0).map(|e| e.0)
    }

    fn arm_held_at(&self, since: Instant) -> Option<Instant> {
        let log = self.arm.lock().unwrap();
        log.iter().find(|(t, m)| *t >= since && m.source == CommandSource::SafetyHold).map(|e| e.0)
    }

    fn both_driving(&self, since: Instant, timeout: Duration) -> Option<Instant> {
        wait_for(timeout, || (self.base_driving(since) && self.arm_driving(since)).then(Instant::now))
    }

    /// Latency and rate of the z_t received in `[from, to)`. The rate is the count over the span of the
    /// coordinator's own stamps on them, so it measures what the publisher produced and the links delivered,
    /// not how much the receiving side got done in a window of its own time.
    fn latency(&self, from: Instant, to: Instant) -> Latency {
        let got: Vec<Arrival> =
            self.latents.lock().unwrap().iter().filter(|(t, _)| *t >= from && *t < to).map(|e| e.1).collect();
        let mut ms: Vec<f64> = got.iter().map(|a| a.latency_ms).collect();
        ms.sort_by(f64::total_cmp);
        let pick = |q: f64| ms.get(((ms.len() as f64 - 1.0) * q).round() as usize).copied().unwrap_or(f64::NAN);
        let span = |f: fn(&Arrival) -> u64| got.iter().map(f).min().zip(got.iter().map(f).max());
        let (span_s, hz) = match span(|a| a.stamp_ns) {
            Some((first, last)) if last > first => {
                let s = (last - first) as f64 / 1e9;
                (s, (got.len() - 1) as f64 / s)
            }
            _ => (0.0, f64::NAN),
        };
        // z_t the coordinator numbered in that span but that never arrived.
        let mut seqs: Vec<u64> = got.iter().map(|a| a.seq).collect();
        seqs.sort_unstable();
        seqs.dedup();
        let missing = span(|a| a.seq).map_or(0, |(first, last)| (last - first + 1) - seqs.len() as u64);
        Latency { n: got.len(), span_s, hz, missing, p50: pick(0.5), p95: pick(0.95), max: pick(1.0) }
    }

    /// Safe-stop episodes (policy -> hold transitions) of each side and the base's driving share in a window.
    fn behaviour(&self, from: Instant, to: Instant) -> Behaviour {
        let in_window = |t: &Instant| *t >= from && *t < to;
        let sources_base: Vec<CommandSource> =
            self.base.lock().unwrap().iter().filter(|(t, _)| in_window(t)).map(|(_, m)| m.source).collect();
        let sources_arm: Vec<CommandSource> =
            self.arm.lock().unwrap().iter().filter(|(t, _)| in_window(t)).map(|(_, m)| m.source).collect();
        let stops = |s: &[CommandSource]| {
            s.windows(2).filter(|w| w[0] == CommandSource::Policy && w[1] == CommandSource::SafetyHold).count()
        };
        let driving = sources_base.iter().filter(|s| **s == CommandSource::Policy).count();
        let holds = |s: &[CommandSource]| s.iter().filter(|s| **s == CommandSource::SafetyHold).count();
        Behaviour {
            base_safe_stops: stops(&sources_base),
            arm_safe_stops: stops(&sources_arm),
            base_commands: sources_base.len(),
            arm_commands: sources_arm.len(),
            base_holds: holds(&sources_base),
            arm_holds: holds(&sources_arm),
            base_driving_share: driving as f64 / sources_base.len().max(1) as f64,
        }
    }

    /// An agent's count of z_t it has received (its introspection status).
    fn latent_updates(&self, role: Role) -> Option<u64> {
        let reports = self.node.query_introspection(Duration::from_secs(2)).ok()?;
        reports.into_iter().find(|r| r.role == role.name())?.status["latent_updates"].as_u64()
    }
}

#[derive(Debug)]
struct Latency {
    n: usize,
    /// Span of the coordinator's stamps on the z_t received, seconds.
    span_s: f64,
    /// Received z_t per second of that span.
    hz: f64,
    /// Sequence numbers in that span that were not received.
    missing: u64,
    p50: f64,
    p95: f64,
    max: f64,
}

impl std::fmt::Display for Latency {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} z_t at {:.2} Hz over {:.2} s of the coordinator's clock ({} missing), latency p50 {:.2} ms, \
             p95 {:.2} ms, max {:.2} ms",
            self.n, self.hz, self.span_s, self.missing, self.p50, self.p95, self.max
        )
    }
}

#[derive(Debug)]
struct Behaviour {
    base_safe_stops: usize,
    arm_safe_stops: usize,
    /// Commands of each side in the window, and how many of them were safety holds.
    base_commands: usize,
    arm_commands: usize,
    base_holds: usize,
    arm_holds: usize,
    base_driving_share: f64,
}

/// The whole deployment. Fields drop in order: the observer's session, the programs, the relays, then the
/// namespaces (which must outlive everything running inside them).
struct Deployment {
    observer: Observer,
    procs: Vec<Proc>,
    coordinator_relay: Relay,
    _observer_relay: Relay,
    workstation: Link,
    lab: Lab,
}

/// Waits until something listens on `addr` inside `ns`.
fn wait_listening(ns: &str, addr: SocketAddr, timeout: Duration) -> bool {
    wait_for(timeout, || {
        let ok =
            in_netns(ns, || TcpStream::connect_timeout(&addr, Duration::from_millis(200)).is_ok()).unwrap_or(false);
        if !ok {
            std::thread::sleep(Duration::from_millis(50));
        }
        ok.then_some(())
    })
    .is_some()
}

fn deploy(mut lab: Lab) -> Deployment {
    let robot = robot_name("multihost");
    let dir = std::env::temp_dir().join(format!("falcon-tests/{robot}"));
    std::fs::create_dir_all(&dir).unwrap();
    let hub = lab.namespace("robot").unwrap();
    let mut links = Vec::new();
    for (i, host) in ["sensors", "workstation", "arm", "base"].into_iter().enumerate() {
        let ns = lab.namespace(host).unwrap();
        links.push(lab.link(&hub, &ns, i as u8 + 1).unwrap());
    }
    let [sensors, workstation, arm, base] = <[Link; 4]>::try_from(links).unwrap();
    let toml = |name: &str, mode: &str, json5: &str| {
        let path = dir.join(name);
        let text = format!(
            "robot = \"{robot}\"\n[zenoh]\nmode = \"{mode}\"\nconfig_file = \"{}\"\n",
            profile(json5).display()
        );
        std::fs::write(&path, text).unwrap();
        path.display().to_string()
    };
    let (router_cfg, client_cfg) =
        (toml("router.toml", "router", "router.json5"), toml("falcon.toml", "client", "client.json5"));
    let spawn = |ns: &str, name: &str, program: &str, cfg: &str, args: &[&str]| {
        let mut cmd = lab.command(ns, &binary(program));
        cmd.args(["--config", cfg, "--log", "info,zenoh=warn"]).args(args);
        spawn_logged(name, cmd, dir.join(format!("{name}.log")))
    };
    let router_at = |link: &Link| format!("tcp/{}:{PORT}", link.a_addr);
    let mut procs = vec![spawn(
        &hub,
        "router",
        "falcon-test-rig",
        &router_cfg,
        &["--listen", &format!("tcp/0.0.0.0:{PORT}"), "--no-sensors"],
    )];
    assert!(wait_listening(&hub, ([127, 0, 0, 1], PORT).into(), Duration::from_secs(10)), "router never listened");

    // The coordinator's link to the router runs through the relay (in the workstation's namespace, over its veth).
    let coordinator_relay = Relay::start(
        Side::netns(&workstation.b_ns, ([127, 0, 0, 1], PORT).into()),
        Side::netns(&workstation.b_ns, (workstation.a_addr, PORT).into()),
        Impairment::NONE,
        5,
    )
    .unwrap();
    // The observer's socket to the router is opened in the base agent's namespace.
    let observer_relay = Relay::start(
        Side::host(([127, 0, 0, 1], 0).into()),
        Side::netns(&base.b_ns, (base.a_addr, PORT).into()),
        Impairment::NONE,
        6,
    )
    .unwrap();
    let mut config = FalconConfig::load(Path::new(&client_cfg)).unwrap();
    config.zenoh.mode = ZenohMode::Client;
    config.zenoh.connect = vec![format!("tcp/{}", observer_relay.addr())];
    let observer = Observer::open(&config);

    procs.push(spawn(&sensors.b_ns, "rig", "falcon-test-rig", &client_cfg, &["--connect", &router_at(&sensors)]));
    let coordinator_endpoint = format!("tcp/127.0.0.1:{PORT}");
    procs.push(spawn(
        &workstation.b_ns,
        "coordinator",
        "test-coordinator",
        &client_cfg,
        &["--connect", &coordinator_endpoint, "--encoder-double", "phases=4"],
    ));
    procs.push(spawn(
        &arm.b_ns,
        "agent-arm",
        "test-agent-arm",
        &client_cfg,
        &["--connect", &router_at(&arm), "--policy-double", "x=0.35,z=0.28"],
    ));
    procs.push(spawn(
        &base.b_ns,
        "agent-base",
        "test-agent-base",
        &client_cfg,
        &["--connect", &router_at(&base), "--policy-double", "vx=0.2,wz=0.1"],
    ));
    Deployment { observer, procs, coordinator_relay, _observer_relay: observer_relay, workstation, lab }
}

fn measure(d: &Deployment, secs: f64) -> (Latency, Behaviour, Option<f64>) {
    let before = d.observer.latent_updates(Role::AgentBase);
    let from = Instant::now();
    std::thread::sleep(Duration::from_secs_f64(secs));
    let to = Instant::now();
    let after = d.observer.latent_updates(Role::AgentBase);
    // The base agent's own count of z_t received over the window, as a rate (its status refreshes every
    // 200 ms, so this is approximate).
    let agent_hz = before.zip(after).map(|(b, a)| a.saturating_sub(b) as f64 / (to - from).as_secs_f64());
    (d.observer.latency(from, to), d.observer.behaviour(from, to), agent_hz)
}

#[test]
fn three_programs_on_separate_hosts_through_a_router_with_link_faults() {
    let started = Instant::now();
    let Some(lab) = lab_or_skip("three_programs_on_separate_hosts_through_a_router_with_link_faults") else {
        return;
    };
    let mut d = deploy(lab);
    let obs = &d.observer;

    // 1. z_t crosses the hosts: both agents drive from it and report receiving it.
    let t0 = Instant::now();
    assert!(obs.both_driving(t0, Duration::from_secs(30)).is_some(), "agents never drove from z_t across hosts");
    for role in [Role::AgentArm, Role::AgentBase] {
        let n = wait_for(Duration::from_secs(5), || obs.latent_updates(role).filter(|n| *n > 0));
        assert!(n.is_some(), "{role} reports no z_t received");
    }
    let (direct, _, agent_hz) = measure(&d, RATE_WINDOW_S);
    eprintln!("[multihost] direct links: {direct}; base agent counts {:.1} Hz", agent_hz.unwrap_or(f64::NAN));
    assert!(direct.n > 0, "no z_t reached the base agent's namespace");
    assert!(direct.hz >= MIN_LATENT_HZ && direct.missing == 0, "direct links: {direct}");

    // 2. The workstation's cable is pulled: both agents safe-stop within the z_t timeout, and drive again
    //    when it is plugged back (TCP retransmits; the Zenoh session survives a short outage).
    let ws = d.workstation.clone();
    d.lab.set_up(&ws.b_ns, &ws.b_dev, false).unwrap();
    let down = Instant::now();
    let base_stop = wait_for(Duration::from_secs(3), || obs.base_held_at(down)).expect("base kept driving");
    let arm_stop = wait_for(Duration::from_secs(3), || obs.arm_held_at(down)).expect("arm kept driving");
    eprintln!("[multihost] link down: base safe-stop after {:?}, arm after {:?}", base_stop - down, arm_stop - down);
    assert!(base_stop - down <= SAFE_STOP_BOUND && arm_stop - down <= SAFE_STOP_BOUND);
    std::thread::sleep(Duration::from_millis(1500).saturating_sub(down.elapsed()));
    let quiet = Instant::now() - Duration::from_millis(300);
    assert!(!obs.base_driving(quiet) && !obs.arm_driving(quiet), "an agent drove without z_t");
    d.lab.set_up(&ws.b_ns, &ws.b_dev, true).unwrap();
    let up = Instant::now();
    let resumed =
        obs.both_driving(up, Duration::from_secs(15)).expect("agents did not resume after the link came back");
    eprintln!("[multihost] link up: both agents driving again after {:?}", resumed - up);

    // 3. 20 ms one-way delay on the workstation's link.
    d.coordinator_relay.set(Impairment::delay(Duration::from_millis(20)));
    std::thread::sleep(Duration::from_millis(300));
    let (delayed, behaviour, agent_hz) = measure(&d, RATE_WINDOW_S);
    eprintln!(
        "[multihost] +20 ms delay: {delayed}; base agent counts {:.1} Hz; safe-stops base {} arm {}",
        agent_hz.unwrap_or(f64::NAN),
        behaviour.base_safe_stops,
        behaviour.arm_safe_stops
    );
    assert!(delayed.n > 0);
    // The relay is really in the coordinator's path (and nothing else is broken): latency includes the delay.
    assert!(delayed.p50 >= 20.0 && delayed.p50 < 1000.0, "{delayed}");
    // docs/deployment.md: 20 ms costs neither rate nor safety.
    assert!(delayed.hz >= MIN_LATENT_HZ && delayed.missing == 0, "+20 ms delay: {delayed}");
    assert!(behaviour.base_commands > 0 && behaviour.arm_commands > 0, "no commands observed: {behaviour:?}");
    assert!(
        behaviour.base_holds == 0 && behaviour.arm_holds == 0,
        "a safe-stop under +20 ms delay: {behaviour:?}; {delayed}"
    );

    // 4. 5 % segment loss (plus the 20 ms): TCP delivers everything, late; report what the agents do.
    d.coordinator_relay.set(Impairment::lossy(0.05, Duration::from_millis(20)));
    let lost_before = d.coordinator_relay.stats().retransmitted;
    let (lossy, behaviour, agent_hz) = measure(&d, 8.0);
    let retransmitted = d.coordinator_relay.stats().retransmitted - lost_before;
    eprintln!(
        "[multihost] 5% loss + 20 ms: {lossy}; base agent counts {:.1} Hz; {retransmitted} segments retransmitted; \
         safe-stops base {} arm {}; base driving {:.0}% of its commands",
        agent_hz.unwrap_or(f64::NAN),
        behaviour.base_safe_stops,
        behaviour.arm_safe_stops,
        behaviour.base_driving_share * 100.0
    );
    assert!(retransmitted > 0, "the loss model never fired");
    // TCP delivers every z_t, late: none of those the coordinator published in the window is missing.
    assert!(lossy.n > 0 && lossy.missing == 0, "5% loss: {lossy}");
    for p in d.procs.iter_mut() {
        assert!(p.is_running(), "{} died on a lossy link:\n{}", p.name, p.log_tail());
    }
    d.coordinator_relay.set(Impairment::NONE);
    let clean = Instant::now();
    assert!(obs.both_driving(clean, Duration::from_secs(10)).is_some(), "agents did not drive after the loss");

    // 5. The relay cuts the workstation's connection outright: Zenoh's session ends; agents stop, and the
    //    coordinator's client reconnects once the link is restored.
    d.coordinator_relay.cut();
    let cut = Instant::now();
    let stop = wait_for(Duration::from_secs(3), || obs.base_held_at(cut)).expect("base kept driving after the cut");
    eprintln!("[multihost] connection cut: base safe-stop after {:?}", stop - cut);
    assert!(stop - cut <= SAFE_STOP_BOUND);
    std::thread::sleep(Duration::from_millis(1000));
    d.coordinator_relay.restore();
    let restored = Instant::now();
    let back = obs.both_driving(restored, Duration::from_secs(15)).expect("coordinator did not reconnect");
    eprintln!(
        "[multihost] connection restored: driving again after {:?} (relay saw {} connections); whole test {:?}",
        back - restored,
        d.coordinator_relay.stats().connections,
        started.elapsed()
    );
    assert!(d.coordinator_relay.stats().connections >= 2, "the coordinator never reconnected through the relay");
}

#[test]
fn lab_namespaces_and_veths_are_gone_after_drop_even_on_panic() {
    let Some(lab) = lab_or_skip("lab_namespaces_and_veths_are_gone_after_drop_even_on_panic") else {
        return;
    };
    let outcome = std::panic::catch_unwind(std::panic::AssertUnwindSafe(move || {
        let mut lab: Lab = lab;
        let a = lab.namespace("a").unwrap();
        let b = lab.namespace("b").unwrap();
        let link = lab.link(&a, &b, 9).unwrap();
        // The two ends reach each other across the veth (sockets opened inside each namespace).
        let server = in_netns(&b, || std::net::TcpListener::bind((link.b_addr, 0))).unwrap().unwrap();
        let addr = server.local_addr().unwrap();
        in_netns(&a, || TcpStream::connect_timeout(&addr, Duration::from_secs(2))).unwrap().expect("across the veth");
        // Unwind out of the lab (without the panic hook's noise), carrying the names to check.
        std::panic::resume_unwind(Box::new((lab.namespaces().to_vec(), link)))
    }));
    let (namespaces, link) = match outcome {
        Ok(()) => unreachable!("the closure always unwinds"),
        Err(payload) => *payload.downcast::<(Vec<String>, Link)>().expect("the test's own unwind"),
    };
    let run = |args: &[&str]| String::from_utf8(std::process::Command::new("ip").args(args).output().unwrap().stdout);
    let listed = run(&["netns", "list"]).unwrap();
    for ns in &namespaces {
        assert!(!listed.lines().any(|l| l.split_whitespace().next() == Some(ns)), "{ns} left behind");
    }
    // The veths never existed in the host's namespace, and are gone with theirs.
    let host_links = run(&["link"]).unwrap();
    assert!(!host_links.contains(&link.a_dev) && !host_links.contains(&link.b_dev), "a lab veth in the host");
}
