//! The recorder over Zenoh on 127.0.0.1: a router node publishes an episode, the recorder writes its file.

mod common;

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use common::*;
use falcon_common::config::ZenohMode;
use falcon_common::msg::{BaseState, ClockTick, EpisodeControl};
use falcon_common::transport::Node;
use falcon_common::{Clock, FalconConfig, Role};
use falcon_record::{episode_file_name, run_recorder, EpisodeReader};
use zenoh::Wait;

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

fn wait_until(timeout: Duration, mut check: impl FnMut() -> bool) -> bool {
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
fn recorder_writes_one_file_per_episode_from_zenoh() {
    let robot = format!("rec-test-{}", std::process::id());
    let port = free_port();
    let mut router_config = FalconConfig { robot: robot.clone(), ..FalconConfig::default() };
    router_config.zenoh.mode = ZenohMode::Router;
    router_config.zenoh.listen = vec![format!("tcp/127.0.0.1:{port}")];
    let router = Node::open(&router_config, Role::Tool, Clock::Wall).expect("opening the test router");

    let mut recorder_config = FalconConfig { robot: robot.clone(), ..FalconConfig::default() };
    recorder_config.zenoh.mode = ZenohMode::Client;
    recorder_config.zenoh.connect = vec![format!("tcp/127.0.0.1:{port}")];
    let out = temp_dir("recorder");
    let stop = Arc::new(AtomicBool::new(false));
    let handle = {
        let (out, stop) = (out.clone(), stop.clone());
        std::thread::spawn(move || {
            let node = Node::open(&recorder_config, Role::Recorder, Clock::Wall).expect("opening the recorder node");
            run_recorder(&node, &out, || stop.load(Ordering::SeqCst))
        })
    };

    let keys = router.keys().clone();
    let episode = router.publisher::<EpisodeControl>(keys.episode()).unwrap();
    let states = router.publisher::<BaseState>(keys.base_state()).unwrap();
    let ticks = router.publisher::<ClockTick>(keys.clock()).unwrap();
    // The recorder is ready once its introspection lists the episode key.
    assert!(
        wait_until(Duration::from_secs(10), || router
            .query_introspection(Duration::from_millis(500))
            .unwrap_or_default()
            .iter()
            .any(|r| r.role == Role::Recorder.name() && r.subscriptions.contains(&keys.episode()))),
        "the recorder never came up"
    );
    std::thread::sleep(Duration::from_millis(300));

    // Before any Reset: ignored.
    states.put(&base_state(999)).unwrap();
    std::thread::sleep(Duration::from_millis(100));
    episode.put(&reset(1)).unwrap();
    std::thread::sleep(Duration::from_millis(100));
    for i in 0..50 {
        states.put(&base_state(i)).unwrap();
        if i % 5 == 0 {
            ticks.put(&tick(i)).unwrap();
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    // Garbage on a data key: counted, never recorded.
    router.session().put(keys.base_state(), vec![1u8, 2, 3]).wait().unwrap();
    std::thread::sleep(Duration::from_millis(100));
    episode.put(&result(1)).unwrap();
    std::thread::sleep(Duration::from_millis(100));
    // After the Result: ignored. Then a second episode, still open when the recorder stops.
    states.put(&base_state(1000)).unwrap();
    episode
        .put(&EpisodeControl::Reset { episode_id: 2, task_id: "t2/x".into(), seed: 7, region: "lab".into() })
        .unwrap();
    std::thread::sleep(Duration::from_millis(100));
    states.put(&base_state(2000)).unwrap();
    std::thread::sleep(Duration::from_millis(300));
    stop.store(true, Ordering::SeqCst);
    let stats = handle.join().unwrap().unwrap();
    println!("{stats}");

    assert_eq!(stats.episodes, 2);
    assert_eq!(stats.completed, 1);
    assert_eq!(stats.interrupted, 1);
    assert_eq!(stats.dropped_invalid, 1);
    assert_eq!(stats.outside_episode, 2);
    assert_eq!(stats.dropped_queue_full, 0);
    assert_eq!(stats.files.len(), 2);

    let first = out.join(episode_file_name(1, "t1", 42));
    assert_eq!(stats.files[0].path, first);
    let ep = EpisodeReader::open(&first).unwrap();
    assert!(!ep.truncated);
    assert_eq!(
        (ep.meta.episode_id, ep.meta.task_id.as_str(), ep.meta.seed, ep.meta.region.as_str()),
        (1, "t1", 42, "kitchen")
    );
    assert_eq!(ep.meta.extra.get("robot"), Some(&robot));
    let got: Vec<BaseState> = ep.decode::<BaseState>(&keys.base_state()).into_iter().map(|(_, s)| s).collect();
    assert_eq!(got, (0..50).map(base_state).collect::<Vec<_>>(), "every state in order, nothing outside the episode");
    assert_eq!(ep.decode::<ClockTick>(&keys.clock()).len(), 10);
    let control: Vec<EpisodeControl> = ep.decode(&keys.episode()).into_iter().map(|(_, c)| c).collect();
    assert_eq!(control, vec![reset(1), result(1)]);
    assert_eq!(ep.messages.len(), 50 + 10 + 2);

    let second = EpisodeReader::open(out.join(episode_file_name(2, "t2_x", 7))).unwrap();
    assert!(!second.truncated, "stopping finishes the open episode");
    assert_eq!(second.meta.task_id, "t2/x");
    let got: Vec<BaseState> = second.decode::<BaseState>(&keys.base_state()).into_iter().map(|(_, s)| s).collect();
    assert_eq!(got, vec![base_state(2000)]);
}
