//! Fault injection on the running system, each with the safe behaviour asserted (issue #5, item 4): a killed
//! coordinator, an agent killed mid-episode under the simulator, stalled head and body cameras, senders whose
//! clocks jump, a full-speed flood of hostile payloads in a fixed schedule, and a recorder killed mid-episode.
//!
//! multiprocess.rs already covers latent loss from the rig, a killed agent with the rig, garbage at 100 Hz, a
//! stalled wrist camera and SIGTERM; these go further (the simulator, introspection state, recovery, timing).

use std::time::{Duration, Instant};

use falcon_common::msg::{BaseState, Camera, CameraFrame, EpisodeControl};
use falcon_common::Role;
use falcon_record::EpisodeReader;
use falcon_tests::faults_support::*;
use falcon_tests::harness::{wait_for, Cluster};

fn agent_status(c: &Cluster, role: Role) -> serde_json::Value {
    c.observer.report(role).unwrap_or_else(|| panic!("{role} does not answer introspection")).status
}

fn reasons(status: &serde_json::Value) -> String {
    status["reasons"].to_string()
}

/// Waits until `role` reports `state` ("Running" or "SafeStop") in its status.
fn wait_state(c: &Cluster, role: Role, state: &str, timeout: Duration) -> serde_json::Value {
    wait_for(timeout, || Some(agent_status(c, role)).filter(|s| s["safety"] == state))
        .unwrap_or_else(|| panic!("{role} never reported {state}: {:?}", agent_status(c, role)))
}

fn mean_vx(states: &[BaseState]) -> f32 {
    assert!(!states.is_empty(), "no base states in the window");
    states.iter().map(|s| s.velocity[0]).sum::<f32>() / states.len() as f32
}

fn sim_status(c: &Cluster) -> serde_json::Value {
    c.observer.report(Role::Simulator).expect("the simulator answers introspection").status
}

#[test]
fn a_killed_coordinator_stops_both_agents_and_a_new_one_brings_them_back() {
    let mut c = Cluster::new("coordkill");
    let _sim = spawn_sim(&mut c, 1, 32);
    let mut coord = spawn_coordinator(&mut c);
    let (_arm, _base) = spawn_agents(&mut c, &[]);
    assert!(both_driving(&c, Instant::now(), Duration::from_secs(20)), "agents never drove from z_t");
    // The coordinator refreshes its status every 200 ms, so the first report may predate its first z_t.
    let first = wait_for(Duration::from_secs(3), || {
        c.observer.report(Role::Coordinator).filter(|r| r.status["published"].as_u64().unwrap_or(0) > 0)
    })
    .unwrap_or_else(|| panic!("coordinator reports no z_t published: {:?}", c.observer.report(Role::Coordinator)));

    coord.kill(); // SIGKILL: no goodbye, the token just vanishes
    let killed = Instant::now();
    let (base_dt, arm_dt) = both_hold_within(&c, killed, Duration::from_secs(3));
    // The agents run on the simulator's clock: the budget holds on that clock. The wall-clock figure is
    // printed; it grows when a loaded host runs the simulator slower than real time.
    let (base_sim, arm_sim) = hold_after_last_latent_on_robot_clock(&c, killed);
    eprintln!(
        "safe-stop after kill -9 of the coordinator: wall clock base {base_dt:?}, arm {arm_dt:?}; \
         simulated clock from the last z_t: base {base_sim:?}, arm {arm_sim:?}"
    );
    assert!(base_sim <= SAFE_STOP_BUDGET && arm_sim <= SAFE_STOP_BUDGET, "base {base_sim:?}, arm {arm_sim:?}");

    // The state says why: both agents in SafeStop for a stale z_t, no z_t counted, no coordinator answering.
    std::thread::sleep(Duration::from_millis(500));
    let mut updates = Vec::new();
    for role in [Role::AgentArm, Role::AgentBase] {
        let s = wait_state(&c, role, "SafeStop", Duration::from_secs(2));
        assert!(reasons(&s).contains("z_t stale"), "{role}: {s:?}");
        updates.push(s["latent_updates"].as_u64().unwrap());
    }
    assert!(c.observer.report(Role::Coordinator).is_none(), "a dead coordinator still answers");
    let quiet = Instant::now();
    std::thread::sleep(Duration::from_millis(400));
    assert!(base_driving(&c, quiet).is_none() && arm_driving(&c, quiet).is_none(), "drove without z_t");
    for (role, &before) in [Role::AgentArm, Role::AgentBase].iter().zip(&updates) {
        let now = agent_status(&c, *role)["latent_updates"].as_u64().unwrap();
        assert_eq!(now, before, "{role} counted z_t with no coordinator");
    }
    assert_eq!(sim_status(&c)["episode_id"], 0, "the episode must still be the one the kill interrupted");

    let _coord = spawn_coordinator(&mut c);
    let restarted = Instant::now();
    assert!(both_driving(&c, restarted, Duration::from_secs(20)), "agents did not resume on the new z_t");
    let second = wait_for(Duration::from_secs(5), || c.observer.report(Role::Coordinator)).expect("new coordinator");
    assert_ne!(second.zid, first.zid, "a new coordinator session");
    for (role, before) in [Role::AgentArm, Role::AgentBase].into_iter().zip(updates) {
        let s = wait_state(&c, role, "Running", Duration::from_secs(3));
        assert!(s["latent_updates"].as_u64().unwrap() > before, "{role} counts no new z_t: {s:?}");
    }
}

#[test]
fn an_agent_killed_mid_episode_leaves_its_base_stopped_by_the_sim_and_the_arm_driving_until_it_rejoins() {
    let mut c = Cluster::new("agentkill");
    let (states, _sub) = watch::<BaseState>(&c, c.observer.node.keys().base_state());
    let mut sim = spawn_sim(&mut c, 1, 32);
    let _coord = spawn_coordinator(&mut c);
    let (_arm, mut base) = spawn_agents(&mut c, &[]);
    assert!(both_driving(&c, Instant::now(), Duration::from_secs(20)), "agents never drove");
    // The simulated base follows the policy's vx = 0.2.
    let moving = wait_for(Duration::from_secs(10), || {
        let now = Instant::now();
        Some(()).filter(|_| mean_vx(&between(&states, now - Duration::from_millis(500), now)) > 0.1)
    });
    assert!(moving.is_some(), "the simulated base never moved");
    let missing_before = sim_status(&c)["base_cmd_missing_steps"].as_u64().unwrap();

    base.kill();
    let killed = Instant::now();
    std::thread::sleep(Duration::from_millis(1600));
    // DESIGN.md: the agents share only z_t, so the arm goes on; the robot's side of base/cmd (here the
    // simulator, as the LLC would) holds the base at zero velocity once the newest command is 300 ms old.
    let after = between(&states, killed + Duration::from_millis(1000), killed + Duration::from_millis(1600));
    assert!(mean_vx(&after).abs() < 0.05, "base still moving {} m/s without its agent", mean_vx(&after));
    let s = sim_status(&c);
    let missing = s["base_cmd_missing_steps"].as_u64().unwrap();
    assert!(missing >= missing_before + 50, "sim counted {missing_before} -> {missing} steps without a command");
    assert_eq!(s["episode_id"], 0, "still the same episode: {s:?}");
    assert!(arm_driving(&c, killed + Duration::from_millis(400)).is_some(), "arm stopped when the base died");
    assert!(arm_holding(&c, killed).is_none(), "arm held for the base agent's death");
    assert!(sim.is_running());

    let _base = spawn_base(&mut c, &[]);
    let restarted = Instant::now();
    assert!(wait_for(Duration::from_secs(20), || base_driving(&c, restarted)).is_some(), "base did not rejoin");
    let moving_again = wait_for(Duration::from_secs(10), || {
        let now = Instant::now();
        Some(()).filter(|_| mean_vx(&between(&states, now - Duration::from_millis(500), now)) > 0.1)
    });
    assert!(moving_again.is_some(), "the simulated base did not move again");
    let m1 = sim_status(&c)["base_cmd_missing_steps"].as_u64().unwrap();
    std::thread::sleep(Duration::from_millis(1000));
    let m2 = sim_status(&c)["base_cmd_missing_steps"].as_u64().unwrap();
    assert!(m2 - m1 < 10, "base commands still missing after the rejoin: {m1} -> {m2}");
    assert_eq!(sim_status(&c)["episode_id"], 0);
}

#[test]
fn a_stalled_head_camera_holds_the_base_only_a_stalled_body_camera_both_and_both_recover() {
    let mut c = Cluster::new("headstall");
    let src = SensorSource::start(&c, SourceOptions { latent_hz: Some(20.0), ..SourceOptions::default() });
    let (_arm, _base) = spawn_agents(&mut c, &[]);
    assert!(both_driving(&c, Instant::now(), Duration::from_secs(20)), "agents never drove");

    src.pause(Camera::Head);
    let paused = Instant::now();
    let held = wait_for(Duration::from_secs(3), || base_holding(&c, paused)).expect("base drove on a stalled head cam");
    eprintln!("base held {:?} after the head camera stalled", held - paused);
    assert!(held - paused <= SAFE_STOP_BUDGET, "base took {:?}", held - paused);
    let s = wait_state(&c, Role::AgentBase, "SafeStop", Duration::from_secs(2));
    assert!(reasons(&s).contains("Head camera stale"), "{s:?}");
    // The head camera is the base's alone: the arm drives on.
    std::thread::sleep(Duration::from_millis(300));
    assert!(arm_driving(&c, held + Duration::from_millis(200)).is_some(), "arm stopped for the base's camera");
    assert!(arm_holding(&c, paused).is_none(), "arm held for the head camera");

    src.resume(Camera::Head);
    let resumed = Instant::now();
    assert!(wait_for(Duration::from_secs(5), || base_driving(&c, resumed)).is_some(), "base did not resume");
    wait_state(&c, Role::AgentBase, "Running", Duration::from_secs(2));

    // The body camera belongs to both sides.
    src.pause(Camera::Body);
    let paused = Instant::now();
    let (base_dt, arm_dt) = both_hold_within(&c, paused, Duration::from_secs(3));
    assert!(base_dt <= SAFE_STOP_BUDGET && arm_dt <= SAFE_STOP_BUDGET, "base {base_dt:?}, arm {arm_dt:?}");
    for role in [Role::AgentArm, Role::AgentBase] {
        let s = wait_state(&c, role, "SafeStop", Duration::from_secs(2));
        assert!(reasons(&s).contains("Body camera stale"), "{role}: {s:?}");
    }
    src.resume(Camera::Body);
    assert!(both_driving(&c, Instant::now(), Duration::from_secs(5)), "agents did not resume after the body camera");
}

/// After each clock jump of the sensor/z_t source: the agents drive again (not stuck), still hold within the
/// latent timeout when z_t then stops (not driving on stale data), and resume when it returns. With
/// `hold_allowed` a short hold right after the jump is fine (every input looked old for a moment); without it
/// the jump must not cause any hold.
fn jump_then_check_safety(c: &Cluster, src: &SensorSource, jumps_s: &[i64], hold_allowed: bool) {
    for &jump in jumps_s {
        src.jump_clock(jump * 1_000_000_000);
        let jumped = Instant::now();
        let settle = if hold_allowed { Duration::from_millis(600) } else { Duration::ZERO };
        let again = wait_for(Duration::from_secs(5), || {
            Some(()).filter(|_| base_driving(c, jumped + settle).is_some() && arm_driving(c, jumped + settle).is_some())
        });
        assert!(again.is_some(), "agents stuck after a {jump:+} s clock jump");
        std::thread::sleep(Duration::from_millis(700));
        if !hold_allowed {
            assert!(base_holding(c, jumped).is_none(), "base held after a {jump:+} s jump of the sender's stamps");
            assert!(arm_holding(c, jumped).is_none(), "arm held after a {jump:+} s jump of the sender's stamps");
        }
        src.set_latent(false);
        let off = Instant::now();
        let (base_dt, arm_dt) = both_hold_within(c, off, Duration::from_secs(3));
        eprintln!("{jump:+} s jump: z_t loss caught after base {base_dt:?}, arm {arm_dt:?}");
        assert!(base_dt <= SAFE_STOP_BUDGET && arm_dt <= SAFE_STOP_BUDGET, "base {base_dt:?}, arm {arm_dt:?}");
        src.set_latent(true);
        assert!(both_driving(c, Instant::now(), Duration::from_secs(5)), "no resume after a {jump:+} s jump");
    }
}

#[test]
fn sender_stamps_that_jump_change_nothing_on_wall_clock_agents() {
    // Wall clock: staleness is judged on receipt time, so a sender whose clock steps by +/-30 s neither
    // stops the agents nor hides a lost stream.
    let mut c = Cluster::new("stampjump");
    let src = SensorSource::start(&c, SourceOptions { latent_hz: Some(20.0), ..SourceOptions::default() });
    let (_arm, _base) = spawn_agents(&mut c, &[]);
    assert!(both_driving(&c, Instant::now(), Duration::from_secs(20)), "agents never drove");
    jump_then_check_safety(&c, &src, &[30, -60], false);
}

#[test]
fn a_simulated_clock_that_jumps_forward_or_rewinds_neither_freezes_the_agents_nor_hides_a_lost_z_t() {
    // Sim clock: the source publishes `clock` and stamps with it. +30 s makes every input look old for a moment
    // (a short hold is safe); -30 s is a rewound simulator, which the agents must follow.
    let mut c = Cluster::new("simjump");
    let config = c.write_file("simclock.toml", "[clock]\nsource = \"sim\"\n");
    let config = config.display().to_string();
    let src =
        SensorSource::start(&c, SourceOptions { latent_hz: Some(20.0), sim_clock: true, ..SourceOptions::default() });
    let (_arm, _base) = spawn_agents(&mut c, &["--config", &config]);
    assert!(both_driving(&c, Instant::now(), Duration::from_secs(20)), "agents never drove on sim time");
    jump_then_check_safety(&c, &src, &[30, -60], true);
}

/// Rounds of the flood: every key gets each hostile payload this many times (the camera-sized blob on every
/// `BIG_BLOB_EVERY`-th round), whatever the machine's speed.
const FLOOD_ROUNDS: u64 = 600;

#[test]
fn a_full_speed_flood_of_oversized_and_malformed_payloads_is_counted_with_bounded_memory() {
    let mut c = Cluster::new("flood");
    let _src = SensorSource::start(&c, SourceOptions::default());
    let mut coord = spawn_coordinator(&mut c);
    let (mut arm, mut base) = spawn_agents(&mut c, &[]);
    assert!(both_driving(&c, Instant::now(), Duration::from_secs(20)), "agents never drove");

    let roles = [Role::Coordinator, Role::AgentArm, Role::AgentBase];
    let reports: Vec<_> = roles.iter().map(|&r| c.observer.report(r).expect("answers")).collect();
    let mut keys: Vec<String> = reports.iter().flat_map(|r| r.subscriptions.clone()).collect();
    keys.sort();
    keys.dedup();
    let before: Vec<_> = [&mut coord, &mut arm, &mut base].map(sample_proc).to_vec();

    let flood = {
        let keys = keys.clone();
        let c = &c;
        std::thread::scope(|s| {
            let flooder = s.spawn(move || flood(c, &keys, FLOOD_ROUNDS));
            // Peak memory while it runs.
            let mut peak: Vec<f64> = before.iter().map(|p| p.rss_mb).collect();
            while !flooder.is_finished() {
                for (i, pid) in [coord.pid(), arm.pid(), base.pid()].into_iter().enumerate() {
                    if let Some(p) = sample(pid) {
                        peak[i] = peak[i].max(p.rss_mb);
                    }
                }
                std::thread::sleep(Duration::from_millis(100));
            }
            (flooder.join().unwrap().expect("flood"), peak)
        })
    };
    let (stats, peak) = flood;
    let after: Vec<_> = [&mut coord, &mut arm, &mut base].map(sample_proc).to_vec();
    eprintln!(
        "flood: {} payloads ({} oversized, {:.0} MB) on {} keys in {:.1} s",
        stats.sent,
        stats.oversized,
        stats.bytes as f64 / 1e6,
        keys.len(),
        stats.secs
    );
    for (i, role) in roles.iter().enumerate() {
        let cpu = (after[i].cpu_s - before[i].cpu_s) / stats.secs * 100.0;
        eprintln!(
            "{role:12} RSS {:6.1} MB -> peak {:6.1} -> {:6.1} MB; CPU {cpu:5.1} % of a core during the flood",
            before[i].rss_mb, peak[i], after[i].rss_mb
        );
        assert!(peak[i] < before[i].rss_mb + 100.0, "{role} grew {:.1} MB", peak[i] - before[i].rss_mb);
    }

    // Every payload was sent without loss (blocking publishers), so each receiver counts exactly the flood's
    // schedule for each of its keys, class by class; waiting only covers delivery still in flight.
    let delta = |now: &[u64; 5], then: &[u64; 5]| -> [u64; 4] { std::array::from_fn(|i| now[i + 1] - then[i + 1]) };
    for (role, earlier) in roles.iter().zip(&reports) {
        let counted = |report: &falcon_common::transport::Introspection| -> Vec<(String, [u64; 4], [u64; 4])> {
            report
                .subscriptions
                .iter()
                .map(|key| (key.clone(), delta(&report.counters[key], &earlier.counters[key]), stats.per_key[key]))
                .collect()
        };
        let settled = wait_for(Duration::from_secs(30), || {
            c.observer.report(*role).filter(|r| counted(r).iter().all(|(_, got, sent)| got >= sent))
        });
        let report = settled.or_else(|| c.observer.report(*role)).unwrap_or_else(|| panic!("{role} stopped answering"));
        for (key, got, sent) in counted(&report) {
            // Every class on every key (a clock tick has no invalid value).
            let clock = key == c.observer.node.keys().clock();
            let covered =
                sent.iter().enumerate().all(|(i, &n)| n >= FLOOD_ROUNDS / BIG_BLOB_EVERY || (i == 3 && clock));
            assert!(covered, "{key}: a class of payload left out of the schedule: {sent:?}");
            assert_eq!(
                got, sent,
                "{role} {key}: refused payloads counted (oversized, malformed, version, invalid) differ from those sent"
            );
            let (now, then) = (report.counters[&key], earlier.counters[&key]);
            assert!(now[0] - then[0] >= sent.iter().sum::<u64>(), "{role} {key}: received {then:?} -> {now:?}");
        }
    }
    for p in [&mut coord, &mut arm, &mut base] {
        assert!(p.is_running(), "{} died in the flood:\n{}", p.name, p.log_tail());
    }
    assert!(both_driving(&c, Instant::now(), Duration::from_secs(10)), "agents stopped driving after the flood");
}

#[test]
fn a_recorder_killed_mid_episode_leaves_a_readable_file_up_to_near_the_kill() {
    let mut c = Cluster::new("reckill");
    let out = c.dir.join("recordings");
    let _cleanup = RemoveOnDrop(out.clone());
    let mut recorder = spawn_recorder(&mut c, &out);
    let episode_key = c.observer.node.keys().episode();
    let ready = wait_for(Duration::from_secs(15), || {
        c.observer.report(Role::Recorder).filter(|r| r.subscriptions.contains(&episode_key))
    });
    assert!(ready.is_some(), "the recorder never came up:\n{}", recorder.log_tail());
    let _sim = spawn_sim(&mut c, 1, 32);
    let opened = wait_for(Duration::from_secs(20), || {
        status_field(&c, Role::Recorder, "recording").and_then(|v| v.as_str().map(str::to_string))
    })
    .expect("the recorder never opened an episode");
    std::thread::sleep(Duration::from_secs(4));

    let kill_ns = falcon_common::clock::wall_ns();
    recorder.kill();
    let episode = EpisodeReader::open(&opened).unwrap_or_else(|e| panic!("{opened}: {e}"));
    eprintln!(
        "{opened}: {} messages in {} chunks, truncated: {:?}",
        episode.messages.len(),
        episode.chunks,
        episode.truncation
    );
    assert!(episode.truncated, "a killed writer cannot have written the footer");
    assert_eq!(episode.meta.episode_id, 0);
    assert_eq!(episode.meta.task_id, "t1");
    let keys = c.observer.node.keys().clone();
    let (resets, bad) = episode.decode_counted::<EpisodeControl>(&keys.episode());
    assert_eq!(bad, 0);
    assert!(resets.iter().any(|(_, m)| matches!(m, EpisodeControl::Reset { episode_id: 0, .. })));
    let (states, bad) = episode.decode_counted::<BaseState>(&keys.base_state());
    assert_eq!(bad, 0, "undecodable base states");
    let (frames, bad) = episode.decode_counted::<CameraFrame>(&keys.camera(Camera::Body));
    assert_eq!(bad, 0, "undecodable body frames");
    let last = episode.messages.last().expect("messages").log_time_ns;
    let first = episode.messages.first().unwrap().log_time_ns;
    let lost_s = kill_ns.saturating_sub(last) as f64 / 1e9;
    let span_s = (last - first) as f64 / 1e9;
    eprintln!(
        "recorded {span_s:.2} s ({} base states, {} body frames); lost the last {lost_s:.2} s",
        states.len(),
        frames.len()
    );
    // Chunks close every second of log time, so at most about a second (plus a poll) is lost.
    assert!(lost_s < 2.0, "the file ends {lost_s:.2} s before the kill");
    assert!(span_s > 2.0, "only {span_s:.2} s recorded");
    assert!(states.len() as f64 > 40.0 * span_s, "{} base states over {span_s:.2} s (50 Hz)", states.len());
    assert!(frames.len() as f64 > 45.0 * span_s, "{} body frames over {span_s:.2} s (60 Hz)", frames.len());
}
