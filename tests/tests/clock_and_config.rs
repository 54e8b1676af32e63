//! Simulated time from the `clock` key, and Zenoh settings from a json5 file.

use std::time::Duration;

use falcon_common::cli::{Runtime, Shutdown};
use falcon_common::config::{ClockSource, FalconConfig};
use falcon_common::msg::ClockTick;
use falcon_common::transport::zenoh_config;
use falcon_common::Role;
use falcon_tests::harness::{wait_for, Cluster};

#[test]
fn a_sim_clock_follows_the_clock_key_and_never_runs_backwards() {
    let c = Cluster::new("simclock");
    let mut config = FalconConfig { robot: c.robot.clone(), ..FalconConfig::default() };
    config.zenoh.connect = vec![c.endpoint()];
    config.clock.source = ClockSource::Sim;
    let rt = Runtime::start(config, Role::AgentBase, Shutdown::default()).unwrap();
    assert!(rt.node.clock().is_simulated());
    assert_eq!(rt.node.clock().now_ns(), 0, "no tick yet");
    let ticks = c.observer.node.publisher::<ClockTick>(c.observer.node.keys().clock()).unwrap();
    let seen = wait_for(Duration::from_secs(10), || {
        ticks.put(&ClockTick { sim_time_ns: 5_000_000_000, step: 500 }).unwrap();
        (rt.node.clock().now_ns() == 5_000_000_000).then_some(())
    });
    assert!(seen.is_some(), "sim time never arrived");
    // A reordered, older tick is ignored; a jump forward is taken. Both are sent again until the jump lands, as
    // above: on a loaded host one put can be late or shed, and the older tick must never win either way.
    let jumped = wait_for(Duration::from_secs(10), || {
        ticks.put(&ClockTick { sim_time_ns: 1_000_000_000, step: 100 }).unwrap();
        ticks.put(&ClockTick { sim_time_ns: 9_000_000_000, step: 900 }).unwrap();
        (rt.node.clock().now_ns() == 9_000_000_000).then_some(())
    });
    assert!(jumped.is_some());
}

#[test]
fn zenoh_settings_come_from_a_json5_file_with_explicit_fields_on_top() {
    let dir = std::env::temp_dir().join(format!("falcon-json5-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("zenoh.json5");
    std::fs::write(&path, "{ mode: \"client\", connect: { endpoints: [\"tcp/10.1.2.3:7447\"] } }").unwrap();
    let mut z = FalconConfig::default().zenoh;
    z.config_file = Some(path.clone());
    z.listen = vec!["tcp/127.0.0.1:0".into()];
    let config = zenoh_config(&z).unwrap();
    let text = format!("{config}");
    assert!(text.contains("10.1.2.3:7447"), "connect endpoint from the file: {text}");
    assert!(text.contains("127.0.0.1:0"), "listen endpoint from our config");
    // A broken file is refused with its path.
    std::fs::write(&path, "{ mode: ").unwrap();
    let err = zenoh_config(&z).unwrap_err().to_string();
    assert!(err.contains("zenoh.config_file") && err.contains("zenoh.json5"), "{err}");
}
