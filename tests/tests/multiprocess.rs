//! The three programs as separate OS processes with separate Zenoh sessions, on localhost.

use std::collections::BTreeSet;
use std::time::{Duration, Instant};

use falcon_common::msg::{CommandSource, ControlHolder, EpisodeControl};
use falcon_common::Role;
use falcon_tests::harness::{first_after, wait_for, Cluster, Proc};

const ARM: &str = "test-agent-arm";
const BASE: &str = "test-agent-base";
const COORD: &str = "test-coordinator";
const RIG: &str = "falcon-test-rig";
/// Default z_t timeout (300 ms) plus the 100 ms the issue allows.
const SAFE_STOP_BUDGET: Duration = Duration::from_millis(400);

fn spawn_agents(c: &mut Cluster) -> (Proc, Proc) {
    let arm = c.spawn(ARM, &["--policy-double", "x=0.35,z=0.28"]);
    let base = c.spawn(BASE, &["--policy-double", "vx=0.2,wz=0.1"]);
    (arm, base)
}

fn base_driving(c: &Cluster, since: Instant) -> Option<Instant> {
    first_after(&c.observer.base_cmds, since, |m| m.source == CommandSource::Policy && (m.vx - 0.2).abs() < 1e-6)
        .map(|(t, _)| t)
}

fn arm_driving(c: &Cluster, since: Instant) -> Option<Instant> {
    first_after(&c.observer.arm_targets, since, |m| m.source == CommandSource::Policy).map(|(t, _)| t)
}

fn base_holding(c: &Cluster, since: Instant) -> Option<Instant> {
    first_after(&c.observer.base_cmds, since, |m| {
        m.source == CommandSource::SafetyHold && m.vx == 0.0 && m.vy == 0.0 && m.wz == 0.0
    })
    .map(|(t, _)| t)
}

fn arm_holding(c: &Cluster, since: Instant) -> Option<Instant> {
    first_after(&c.observer.arm_targets, since, |m| m.source == CommandSource::SafetyHold).map(|(t, _)| t)
}

fn both_driving(c: &Cluster, since: Instant, timeout: Duration) -> bool {
    wait_for(timeout, || Some(()).filter(|_| base_driving(c, since).is_some() && arm_driving(c, since).is_some()))
        .is_some()
}

#[test]
fn latent_loss_puts_both_agents_in_safe_stop_in_time_and_they_resume() {
    let mut c = Cluster::new("zloss");
    let _rig = c.spawn(RIG, &[]);
    let mut coord = c.spawn(COORD, &["--encoder-double", "phases=4"]);
    let (_arm, _base) = spawn_agents(&mut c);

    let t0 = Instant::now();
    assert!(both_driving(&c, t0, Duration::from_secs(20)), "agents never drove from z_t");
    // z_t reached both agents: each reports the latents it received (agents refresh their status every
    // 200 ms, so the first report may predate the first z_t).
    for role in [Role::AgentArm, Role::AgentBase] {
        let counted = wait_for(Duration::from_secs(3), || {
            c.observer.report(role).filter(|r| r.status["latent_updates"].as_u64().unwrap_or(0) > 0)
        });
        assert!(counted.is_some(), "{role}: {:?}", c.observer.report(role).map(|r| r.status));
    }

    coord.kill();
    let killed = Instant::now();
    let base_stop = wait_for(Duration::from_secs(3), || base_holding(&c, killed)).expect("base never held");
    let arm_stop = wait_for(Duration::from_secs(3), || arm_holding(&c, killed)).expect("arm never held");
    let (base_dt, arm_dt) = (base_stop - killed, arm_stop - killed);
    eprintln!("safe-stop after coordinator kill: base {base_dt:?}, arm {arm_dt:?}");
    assert!(base_dt <= SAFE_STOP_BUDGET, "base took {base_dt:?}");
    assert!(arm_dt <= SAFE_STOP_BUDGET, "arm took {arm_dt:?}");
    // While z_t is gone, nothing drives.
    std::thread::sleep(Duration::from_millis(500));
    let quiet = Instant::now();
    std::thread::sleep(Duration::from_millis(300));
    assert!(base_driving(&c, quiet).is_none() && arm_driving(&c, quiet).is_none(), "drove without z_t");

    let _coord = c.spawn(COORD, &["--encoder-double", "phases=4"]);
    let restarted = Instant::now();
    assert!(both_driving(&c, restarted, Duration::from_secs(20)), "agents did not resume on fresh z_t");
}

#[test]
fn killed_agent_rejoins_while_the_other_keeps_driving() {
    let mut c = Cluster::new("rejoin");
    let _rig = c.spawn(RIG, &["--latent-hz", "20"]);
    let (_arm, mut base) = spawn_agents(&mut c);
    assert!(both_driving(&c, Instant::now(), Duration::from_secs(20)));

    base.kill();
    let killed = Instant::now();
    std::thread::sleep(Duration::from_millis(500));
    assert!(base_driving(&c, killed + Duration::from_millis(100)).is_none(), "killed base still publishing");
    assert!(arm_driving(&c, killed + Duration::from_millis(400)).is_some(), "arm stopped when the base died");
    assert!(first_after(&c.observer.arm_targets, killed, |m| m.source == CommandSource::SafetyHold).is_none());

    let _base = c.spawn(BASE, &["--policy-double", "vx=0.2,wz=0.1"]);
    let restarted = Instant::now();
    assert!(wait_for(Duration::from_secs(20), || base_driving(&c, restarted)).is_some(), "base did not rejoin");
}

#[test]
fn garbage_on_every_key_is_counted_and_crashes_nothing() {
    let mut c = Cluster::new("garbage");
    let _rig = c.spawn(RIG, &[]);
    let mut coord = c.spawn(COORD, &["--encoder-double", "phases=4"]);
    let (mut arm, mut base) = spawn_agents(&mut c);
    assert!(both_driving(&c, Instant::now(), Duration::from_secs(20)));

    let mut flood = c.spawn(RIG, &["--garbage-secs", "3"]);
    let ok = wait_for(Duration::from_secs(30), || (!flood.is_running()).then_some(()));
    assert!(ok.is_some(), "garbage generator did not finish");

    for p in [&mut coord, &mut arm, &mut base] {
        assert!(p.is_running(), "{} died under garbage:\n{}", p.name, p.log_tail());
    }
    for role in [Role::Coordinator, Role::AgentArm, Role::AgentBase] {
        let report = c.observer.report(role).expect("still answering");
        let dropped: u64 = report.counters.values().map(|c| c[1] + c[2] + c[3] + c[4]).sum();
        assert!(dropped > 0, "{role} counted no drops: {:?}", report.counters);
        for (key, counts) in &report.counters {
            assert!(counts[0] >= counts[1..].iter().sum::<u64>(), "{role} {key}: {counts:?}");
        }
    }
    assert!(both_driving(&c, Instant::now(), Duration::from_secs(10)), "agents stopped driving after the flood");
}

#[test]
fn agents_share_only_the_latent() {
    let mut c = Cluster::new("isolation");
    let _rig = c.spawn(RIG, &[]);
    let _coord = c.spawn(COORD, &["--encoder-double", "phases=4"]);
    let (_arm, _base) = spawn_agents(&mut c);
    assert!(both_driving(&c, Instant::now(), Duration::from_secs(20)));

    let reports = c.observer.introspect();
    let find = |role: Role| reports.iter().find(|r| r.role == role.name()).unwrap_or_else(|| panic!("no {role}"));
    let (arm, base, coord) = (find(Role::AgentArm), find(Role::AgentBase), find(Role::Coordinator));
    let set = |v: &Vec<String>| v.iter().cloned().collect::<BTreeSet<_>>();
    let keys = c.observer.node.keys();

    let arm_reads_from_base: Vec<_> = set(&arm.subscriptions).intersection(&set(&base.publications)).cloned().collect();
    let base_reads_from_arm: Vec<_> = set(&base.subscriptions).intersection(&set(&arm.publications)).cloned().collect();
    assert!(arm_reads_from_base.is_empty(), "agent-arm subscribes to agent-base output: {arm_reads_from_base:?}");
    assert!(base_reads_from_arm.is_empty(), "agent-base subscribes to agent-arm output: {base_reads_from_arm:?}");

    // What they do share is exactly z_t (and estop and episode control, which belong to neither agent).
    let shared: BTreeSet<_> = set(&arm.subscriptions).intersection(&set(&base.subscriptions)).cloned().collect();
    let allowed: BTreeSet<_> =
        [keys.latent(), keys.estop(), keys.episode(), keys.camera(falcon_common::msg::Camera::Body), keys.clock()]
            .into();
    assert!(shared.is_subset(&allowed), "agents share {shared:?}");
    assert!(shared.contains(&keys.latent()));
    // Neither agent reads the other side's state or commands.
    for (report, forbidden) in [
        (
            arm,
            vec![
                keys.base_state(),
                keys.base_cmd(),
                keys.base_joint_cmd(),
                keys.camera(falcon_common::msg::Camera::Head),
            ],
        ),
        (
            base,
            vec![
                keys.arm_state(),
                keys.arm_target(),
                keys.arm_joint_cmd(),
                keys.camera(falcon_common::msg::Camera::Wrist),
            ],
        ),
    ] {
        for key in forbidden {
            assert!(!report.subscriptions.contains(&key), "{} reads {key}", report.role);
        }
    }
    assert_eq!(coord.publications, vec![keys.latent()], "the coordinator publishes z_t only");
}

#[test]
fn teleop_replaces_the_base_while_the_arm_runs_from_z_t_and_estop_stops_both() {
    let mut c = Cluster::new("teleop");
    let _rig = c.spawn(RIG, &[]);
    let _coord = c.spawn(COORD, &["--encoder-double", "phases=4"]);
    let _arm = c.spawn(ARM, &["--policy-double", "x=0.35,z=0.28"]);
    let script = c.write_file(
        "base.teleop",
        "# seconds channel=value\n0.0 vx=0.3 wz=-0.2\n4.0 vx=9.0\n7.0 estop=1\n9.0 estop=0 vx=0.1\n",
    );
    let _teleop = c.spawn(BASE, &["--control", "teleop", "--input", &format!("script:{}", script.display())]);

    let t0 = Instant::now();
    let teleop_cmd = wait_for(Duration::from_secs(20), || {
        first_after(&c.observer.base_cmds, t0, |m| m.source == CommandSource::Teleop && (m.vx - 0.3).abs() < 1e-6)
    });
    assert!(teleop_cmd.is_some(), "teleop never drove the base");
    assert!(wait_for(Duration::from_secs(10), || arm_driving(&c, t0)).is_some(), "arm not driving from z_t");
    // An out-of-range operator command is clamped by the same driver path.
    let clamped = wait_for(Duration::from_secs(15), || {
        first_after(&c.observer.base_cmds, t0, |m| m.source == CommandSource::Teleop && m.vx > 0.31)
    })
    .expect("second script step");
    assert_eq!(clamped.1.vx, falcon_common::config::BaseLimits::default().vx[1]);
    // The operator's estop holds both sides; its release lets both go again.
    let stopped =
        wait_for(Duration::from_secs(15), || base_holding(&c, clamped.0)).expect("estop did not hold the base");
    assert!(
        wait_for(Duration::from_secs(2), || arm_holding(&c, stopped - Duration::from_millis(200))).is_some(),
        "estop did not hold the arm"
    );
    let resumed = wait_for(Duration::from_secs(10), || {
        first_after(&c.observer.base_cmds, stopped, |m| m.source == CommandSource::Teleop && (m.vx - 0.1).abs() < 1e-6)
    });
    assert!(resumed.is_some(), "teleop did not resume after estop release");
    assert!(wait_for(Duration::from_secs(5), || arm_driving(&c, resumed.as_ref().unwrap().0)).is_some());
}

#[test]
fn sigterm_leaves_both_drivers_holding_and_exits_cleanly() {
    let mut c = Cluster::new("sigterm");
    let _rig = c.spawn(RIG, &["--latent-hz", "20"]);
    let (mut arm, mut base) = spawn_agents(&mut c);
    assert!(both_driving(&c, Instant::now(), Duration::from_secs(20)));
    for p in [&mut arm, &mut base] {
        assert_eq!(p.terminate(Duration::from_secs(5)), Some(0), "{} did not exit cleanly:\n{}", p.name, p.log_tail());
    }
    std::thread::sleep(Duration::from_millis(100));
    let last_base = c.observer.base_cmds.lock().unwrap().last().cloned().unwrap().1;
    let last_arm = c.observer.arm_targets.lock().unwrap().last().cloned().unwrap().1;
    assert_eq!(last_base.source, CommandSource::SafetyHold);
    assert_eq!((last_base.vx, last_base.vy, last_base.wz), (0.0, 0.0, 0.0));
    assert_eq!(last_arm.source, CommandSource::SafetyHold);
}

#[test]
fn a_stalled_wrist_camera_holds_the_arm_only() {
    let mut c = Cluster::new("camstall");
    let _rig = c.spawn(RIG, &["--latent-hz", "20", "--stall", "wrist:3"]);
    let (_arm, _base) = spawn_agents(&mut c);
    let t0 = Instant::now();
    assert!(both_driving(&c, t0, Duration::from_secs(20)), "agents never drove");
    // The stall starts 3 s after the rig; wait for the arm to notice (after it first drove).
    let drove = arm_driving(&c, t0).unwrap();
    let held =
        wait_for(Duration::from_secs(10), || arm_holding(&c, drove)).expect("arm kept driving on a stalled camera");
    std::thread::sleep(Duration::from_millis(300));
    let report = c.observer.report(Role::AgentArm).unwrap();
    assert!(report.status["reasons"].to_string().contains("Wrist camera stale"), "{:?}", report.status);
    // The base has its own cameras: it keeps driving.
    std::thread::sleep(Duration::from_millis(300));
    assert!(base_driving(&c, held + Duration::from_millis(200)).is_some(), "base stopped for the arm's camera");
    assert!(base_holding(&c, held).is_none());
}

/// An operator takes the base over from its running policy, drives it, lets go; then takes it again and its
/// process is killed. The arm keeps driving from z_t throughout.
#[test]
fn an_operator_takes_the_base_over_and_hands_it_back_and_a_killed_operator_hands_back_too() {
    const OPERATOR: &str = "test-teleop";
    let mut c = Cluster::new("takeover");
    let _rig = c.spawn(RIG, &[]);
    let _coord = c.spawn(COORD, &["--encoder-double", "phases=4"]);
    let (_arm, _base) = spawn_agents(&mut c);
    let handovers: std::sync::Arc<std::sync::Mutex<Vec<(String, ControlHolder)>>> = Default::default();
    let seen = handovers.clone();
    let _episode = c
        .observer
        .node
        .subscribe::<EpisodeControl, _>(c.observer.node.keys().base_episode(), move |m| {
            if let EpisodeControl::Handover { side, to, .. } = m {
                seen.lock().unwrap().push((side, to));
            }
        })
        .unwrap();
    let t0 = Instant::now();
    assert!(both_driving(&c, t0, Duration::from_secs(20)), "agents never drove from z_t");

    // Watching only (not engaged) changes nothing; engaging takes over; the script drives vx = 0.4, then lets go.
    let script = c.write_file("take.teleop", "0.0 vx=0.1\n1.0 engage=1\n1.1 vx=0.4\n3.0 engage=0\n");
    let mut operator =
        c.spawn(OPERATOR, &["--side", "base", "--no-view", "--input", &format!("script:{}", script.display())]);
    let op_start = Instant::now();
    let taken = wait_for(Duration::from_secs(15), || {
        first_after(&c.observer.base_cmds, op_start, |m| m.source == CommandSource::Teleop && (m.vx - 0.4).abs() < 1e-6)
    })
    .expect("the operator never drove the base");
    assert!(
        first_after(&c.observer.base_cmds, op_start, |m| m.source == CommandSource::Teleop
            && (m.vx - 0.1).abs() < 1e-6)
        .is_none(),
        "an operator who had not engaged drove the base"
    );
    assert!(
        wait_for(Duration::from_secs(3), || arm_driving(&c, taken.0)).is_some(),
        "the arm stopped while the base was taken over"
    );
    let handed_back =
        wait_for(Duration::from_secs(10), || base_driving(&c, taken.0)).expect("the policy never got the base back");
    // Between the operator's last command and the policy's first: a hold at zero velocity.
    let held = first_after(&c.observer.base_cmds, taken.0, |m| m.source == CommandSource::SafetyHold && m.vx == 0.0);
    assert!(held.is_some_and(|(t, _)| t < handed_back), "no hold between operator and policy");
    assert_no_jump_beyond_limits(&c, op_start);
    assert!(operator.terminate(Duration::from_secs(5)).is_some() || !operator.is_running());

    // Taken over again, then the operator's process is killed: the side holds and hands back within the
    // operator timeout (500 ms) plus the hold (500 ms) and the liveliness round trip.
    let script = c.write_file("kill.teleop", "0.0 engage=1 vx=0.3\n");
    let mut operator =
        c.spawn(OPERATOR, &["--side", "base", "--no-view", "--input", &format!("script:{}", script.display())]);
    let again = Instant::now();
    let taken = wait_for(Duration::from_secs(15), || {
        first_after(&c.observer.base_cmds, again, |m| m.source == CommandSource::Teleop && (m.vx - 0.3).abs() < 1e-6)
    })
    .expect("the second operator never drove the base");
    std::thread::sleep(Duration::from_millis(300));
    let killed = Instant::now();
    operator.kill();
    let back = wait_for(Duration::from_secs(10), || base_driving(&c, killed)).expect("a killed operator kept the base");
    assert!(back - killed < Duration::from_secs(5), "hand-back after the operator died took {:?}", back - killed);
    assert!(taken.0 < killed);
    // Counted in `falcon status` (refreshed every 200 ms) and said once per switch on the episode stream.
    let counted = wait_for(Duration::from_secs(3), || {
        let report = c.observer.report(Role::AgentBase)?;
        (report.status["control_switches"] == 6 && report.status["control"] == "policy").then_some(())
    });
    assert!(counted.is_some(), "status: {:?}", c.observer.report(Role::AgentBase).map(|r| r.status));
    use ControlHolder::{HandingBack, Operator, Policy};
    let expected: Vec<_> = [Operator, HandingBack, Policy, Operator, HandingBack, Policy]
        .iter()
        .map(|&h| ("base".to_string(), h))
        .collect();
    let on_stream = wait_for(Duration::from_secs(3), || {
        let got = handovers.lock().unwrap().clone();
        (got.len() >= expected.len()).then_some(got)
    });
    assert_eq!(on_stream.as_ref(), Some(&expected), "handovers on the episode stream");
}

/// No two consecutive base commands differ by more than the driver's clamps allow (its velocity limits: a
/// switch never produces a command outside them).
fn assert_no_jump_beyond_limits(c: &Cluster, since: Instant) {
    let limits = falcon_common::config::BaseLimits::default();
    for (_, m) in c.observer.base_cmds.lock().unwrap().iter().filter(|(t, _)| *t >= since) {
        assert!((limits.vx[0]..=limits.vx[1]).contains(&m.vx), "vx {} outside the clamps", m.vx);
        assert!((limits.wz[0]..=limits.wz[1]).contains(&m.wz), "wz {} outside the clamps", m.wz);
    }
}
