//! Operator tools: a Zenoh router, a status report of every running program, and estop.

use std::time::Duration;

use falcon_common::cli::{Runtime, Shutdown};
use falcon_common::config::{FalconConfig, ZenohMode};
use falcon_common::msg::EStop;
use falcon_common::Role;

/// Runs a Zenoh router (for the multi-host profile) until SIGINT/SIGTERM.
pub fn router(mut config: FalconConfig) -> anyhow::Result<()> {
    config.zenoh.mode = ZenohMode::Router;
    // The default listener only when no json5 file says where to listen: added on top of a secured config it
    // would replace the file's TLS endpoint with plain TCP.
    if config.zenoh.listen.is_empty() && config.zenoh.config_file.is_none() {
        config.zenoh.listen = vec!["tcp/0.0.0.0:7447".into()];
    }
    let rt = Runtime::start(config, Role::Tool, Shutdown::install()?)?;
    tracing::info!(listen = ?rt.config.zenoh.listen, "router up");
    while !rt.shutdown.requested() {
        std::thread::sleep(Duration::from_millis(100));
    }
    Ok(())
}

/// Prints every program's introspection report (declared keys, drop counters, safety status).
pub fn status(config: FalconConfig) -> anyhow::Result<()> {
    let rt = Runtime::start(config, Role::Tool, Shutdown::default())?;
    std::thread::sleep(Duration::from_millis(300));
    let mut reports = rt.node.query_introspection(Duration::from_secs(2))?;
    reports.retain(|r| r.zid != rt.node.session().zid().to_string());
    reports.sort_by(|a, b| a.role.cmp(&b.role));
    if reports.is_empty() {
        println!("no FALCON program answered on robot `{}`", rt.config.robot);
    }
    for r in reports {
        let dropped: u64 = r.counters.values().map(|c| c[1..].iter().sum::<u64>()).sum();
        println!("{} ({})", r.role, r.zid);
        println!("  reads:  {}", r.subscriptions.join(", "));
        println!("  writes: {}", r.publications.join(", "));
        println!("  dropped messages: {dropped}");
        println!("  status: {}", r.status);
    }
    Ok(())
}

/// Engages (or releases) the emergency stop of every driver on the robot.
pub fn estop(config: FalconConfig, release: bool, reason: &str) -> anyhow::Result<()> {
    let rt = Runtime::start(config, Role::Tool, Shutdown::default())?;
    let publisher = rt.node.publisher::<EStop>(rt.node.keys().estop())?;
    std::thread::sleep(Duration::from_millis(300));
    let msg = EStop {
        stamp_ns: rt.node.clock().now_ns(),
        engaged: !release,
        source: "falcon-cli".into(),
        reason: reason.into(),
    };
    // Repeat a few times: estop must arrive even if a link is flaky.
    for _ in 0..5 {
        publisher.put(&msg)?;
        std::thread::sleep(Duration::from_millis(20));
    }
    println!("estop {}", if release { "released" } else { "engaged" });
    Ok(())
}
