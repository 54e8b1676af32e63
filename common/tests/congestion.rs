//! Which streams a full transmission queue may shed: on a wall clock the superseded streams (states, cameras,
//! commands) drop rather than queue, episode control never does; on a simulated clock nothing drops, so a
//! loaded host cannot make a lockstep run differ from its in-process replay.

use std::net::TcpListener;

use falcon_common::clock::SimTime;
use falcon_common::config::{FalconConfig, ZenohMode};
use falcon_common::msg::{BaseCommand, CameraFrame, EpisodeControl};
use falcon_common::transport::Node;
use falcon_common::{Clock, Role};

fn node(clock: Clock) -> Node {
    let port = TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let mut config = FalconConfig { robot: format!("congestion-{}", std::process::id()), ..FalconConfig::default() };
    config.zenoh.mode = ZenohMode::Router;
    config.zenoh.listen = vec![format!("tcp/127.0.0.1:{port}")];
    Node::open(&config, Role::Simulator, clock).unwrap()
}

#[test]
fn wall_clock_streams_drop_under_congestion_and_simulated_clock_streams_wait() {
    let wall = node(Clock::Wall);
    let keys = wall.keys().clone();
    assert!(wall
        .publisher::<CameraFrame>(keys.camera(falcon_common::msg::Camera::Body))
        .unwrap()
        .drops_when_congested());
    assert!(wall.publisher::<BaseCommand>(keys.base_cmd()).unwrap().drops_when_congested());
    assert!(!wall.publisher::<EpisodeControl>(keys.episode()).unwrap().drops_when_congested());
    drop(wall);

    let sim = node(Clock::Sim(SimTime::default()));
    let camera = sim.publisher::<CameraFrame>(keys.camera(falcon_common::msg::Camera::Body)).unwrap();
    assert!(!camera.drops_when_congested(), "a lockstep frame must not be shed");
    assert!(!sim.publisher::<BaseCommand>(keys.base_cmd()).unwrap().drops_when_congested());
}
