//! The controller as the base agent's low-level driver, on Zenoh over localhost: it sends nothing until it
//! knows where the legs are, then leg joint commands with the configured gains, driven by the a_quad it is
//! handed.

use std::net::TcpListener;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use candle_core::{DType, Device};
use candle_nn::{VarBuilder, VarMap};
use falcon_common::config::{FalconConfig, ZenohMode};
use falcon_common::msg::{BaseCommand, BaseState, CommandSource, LegJointCommand};
use falcon_common::transport::Node;
use falcon_common::{Clock, Role};
use falcon_llc::legs::LegThread;
use falcon_llc::{deployed_settings, Actor, ActorCheckpoint, ActorSpec};

fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

fn config(robot: &str, mode: ZenohMode, port: u16) -> FalconConfig {
    let mut config = FalconConfig { robot: robot.into(), ..FalconConfig::default() };
    config.zenoh.mode = mode;
    match mode {
        ZenohMode::Router => config.zenoh.listen = vec![format!("tcp/127.0.0.1:{port}")],
        _ => config.zenoh.connect = vec![format!("tcp/127.0.0.1:{port}")],
    }
    config
}

fn wait_for(timeout: Duration, mut check: impl FnMut() -> bool) -> bool {
    let start = Instant::now();
    while start.elapsed() < timeout {
        if check() {
            return true;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    false
}

#[test]
fn the_leg_thread_commands_the_legs_once_it_has_a_state() {
    let dir = tempfile::tempdir().unwrap();
    let spec = ActorSpec { last_action: false, hidden: vec![16] };
    let varmap = VarMap::new();
    Actor::new(VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu), &spec).unwrap();
    let robot = falcon_robot::RobotModel::embedded().unwrap();
    let trained = deployed_settings(&FalconConfig::default(), &robot);
    ActorCheckpoint::save(dir.path(), &varmap, &spec, &trained, serde_json::Value::Null).unwrap();

    let port = free_port();
    let name = format!("llcwire{port}");
    let robot_side = Node::open(&config(&name, ZenohMode::Router, port), Role::Simulator, Clock::Wall).unwrap();
    let agent = Node::open(&config(&name, ZenohMode::Client, port), Role::AgentBase, Clock::Wall).unwrap();
    let received: Arc<Mutex<Vec<LegJointCommand>>> = Arc::default();
    let sink = received.clone();
    let keys = robot_side.keys().clone();
    let _sub =
        robot_side.subscribe(keys.base_joint_cmd(), move |m: LegJointCommand| sink.lock().unwrap().push(m)).unwrap();
    let state_out = robot_side.publisher::<BaseState>(keys.base_state()).unwrap();

    let legs = LegThread::spawn(&agent, &config(&name, ZenohMode::Client, port), dir.path()).unwrap();
    legs.send(&BaseCommand {
        seq: 1,
        stamp_ns: 0,
        source: CommandSource::Policy,
        vx: 0.3,
        vy: 0.0,
        wz: 0.0,
        pitch: 0.0,
        height: 0.3,
    });
    std::thread::sleep(Duration::from_millis(300));
    assert!(received.lock().unwrap().is_empty(), "no leg command before a state arrived");

    let standing = robot.standing_legs();
    let state = BaseState {
        seq: 1,
        stamp_ns: 0,
        velocity: [0.0; 3],
        pitch: 0.0,
        height: 0.3,
        projected_gravity: [0.0, 0.0, -1.0],
        angular_velocity: [0.0; 3],
        joint_positions: standing,
        joint_velocities: [0.0; 12],
    };
    let arrived = wait_for(Duration::from_secs(20), || {
        state_out.put(&state).unwrap();
        received.lock().unwrap().len() >= 20
    });
    assert!(arrived, "leg commands arrived: {}", received.lock().unwrap().len());
    let summary = legs.stop().unwrap();
    assert!(
        summary.counters.policy_steps >= 1 && summary.counters.joint_cycles >= 4 * (summary.counters.policy_steps - 1)
    );
    let got = received.lock().unwrap();
    for cmd in got.iter() {
        assert_eq!((cmd.kp, cmd.kd), (80.0, 2.0));
        assert!(cmd.validate().is_ok());
        // A random actor moves each joint by at most action_clip * action_scale from the standing pose.
        for (q, s) in cmd.positions.iter().zip(standing) {
            assert!((q - s).abs() <= 4.0 * 0.25 + 1e-4, "{q} vs {s}");
        }
    }
    assert!(got.windows(2).all(|w| w[1].seq > w[0].seq), "in order");
}
