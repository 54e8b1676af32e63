//! ROS 2 cameras: `sensor_msgs/msg/Image` CDR payloads published by a raw Zenoh session on ROS-style keys
//! (zenoh-bridge-ros2dds and rmw_zenoh conventions) feed the programs configured with `source = "ros2"`.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use falcon_common::msg::{encode_ros_image, CdrEndian, CommandSource, RosImage, RosTime};
use falcon_common::transport::Introspection;
use falcon_common::Role;
use falcon_tests::harness::{first_after, wait_for, Cluster};
use zenoh::Wait;

const ARM: &str = "test-agent-arm";
const BASE: &str = "test-agent-base";
const COORD: &str = "test-coordinator";
const RIG: &str = "falcon-test-rig";

/// A ROS namespace unique to this test process (ROS names allow [A-Za-z0-9_] only).
fn ros_namespace(test: &str) -> String {
    format!("{test}_{}", std::process::id())
}

/// A camera frame as a ROS 2 camera driver publishes it: `width` x `height`, rows padded to `step`.
fn cdr_image(encoding: &str, bpp: u32, (width, height): (u32, u32), endian: CdrEndian, shade: u8) -> Vec<u8> {
    let step = width * bpp + 4;
    let data: Vec<u8> = (0..step * height).map(|i| shade.wrapping_add(i as u8)).collect();
    let image = RosImage {
        stamp: RosTime { sec: 1_700_000_000, nanosec: 5 },
        frame_id: "camera_optical_frame",
        height,
        width,
        encoding,
        is_bigendian: u8::from(endian == CdrEndian::Big),
        step,
        data: &data,
    };
    encode_ros_image(&image, endian)
}

/// A plain Zenoh client (not a FALCON node) on 127.0.0.1 that publishes payloads at 30 Hz until dropped,
/// as zenoh-bridge-ros2dds or rmw_zenoh would.
struct RosPublisher {
    session: zenoh::Session,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl RosPublisher {
    fn connect(c: &Cluster) -> Self {
        let mut config = zenoh::Config::default();
        for (key, value) in [
            ("mode", "\"client\"".to_string()),
            ("connect/endpoints", format!("[\"{}\"]", c.endpoint())),
            ("scouting/multicast/enabled", "false".to_string()),
        ] {
            config.insert_json5(key, &value).unwrap();
        }
        let session = zenoh::open(config).wait().expect("opening the raw Zenoh session");
        Self { session, stop: Arc::new(AtomicBool::new(false)), thread: None }
    }

    fn put(&self, key: &str, payload: Vec<u8>) {
        self.session.put(key, payload).wait().unwrap();
    }

    fn stream(&mut self, streams: Vec<(String, Vec<u8>)>) {
        let (session, stop) = (self.session.clone(), self.stop.clone());
        self.thread = Some(std::thread::spawn(move || {
            while !stop.load(Ordering::Relaxed) {
                for (key, payload) in &streams {
                    let _ = session.put(key.as_str(), payload.clone()).wait();
                }
                std::thread::sleep(Duration::from_millis(33));
            }
        }));
    }
}

impl Drop for RosPublisher {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn report(c: &Cluster, role: Role) -> Introspection {
    wait_for(Duration::from_secs(20), || c.observer.report(role)).unwrap_or_else(|| panic!("{role} never answered"))
}

/// [received, oversized, malformed, version, invalid] on `key`.
fn counters(r: &Introspection, key: &str) -> [u64; 5] {
    *r.counters.get(key).unwrap_or_else(|| panic!("{} has no counters on {key}: {:?}", r.role, r.counters))
}

#[test]
fn the_arm_agent_takes_its_cameras_from_ros2_image_topics_of_both_bridges() {
    let mut c = Cluster::new("ros2arm");
    let ns = ros_namespace("ros2arm");
    // Wrist through zenoh-bridge-ros2dds (explicit key), body through rmw_zenoh (topic + domain).
    let config = c.write_file(
        "ros2.toml",
        &format!(
            "[cameras.wrist]\nsource = \"ros2\"\nkey = \"{ns}/wrist/image_raw\"\n\n\
             [cameras.body]\nsource = \"ros2\"\ntopic = \"/{ns}/body/image_raw\"\nbridge = \"rmw_zenoh\"\ndomain_id = 3\n"
        ),
    );
    let wrist_key = format!("{ns}/wrist/image_raw");
    let body_sub = format!("3/{ns}/body/image_raw/sensor_msgs::msg::dds_::Image_/*");
    let body_pub = format!("3/{ns}/body/image_raw/sensor_msgs::msg::dds_::Image_/RIHS01_5f3c0a9e");
    // The rig still publishes native frames: the configured agent must ignore them.
    let _rig = c.spawn(RIG, &["--latent-hz", "20"]);
    let _arm = c.spawn(ARM, &["--config", config.to_str().unwrap(), "--policy-double", "x=0.35,z=0.28"]);

    let r = report(&c, Role::AgentArm);
    let keys = c.observer.node.keys();
    assert!(r.subscriptions.contains(&wrist_key) && r.subscriptions.contains(&body_sub), "{:?}", r.subscriptions);
    for camera in [falcon_common::msg::Camera::Wrist, falcon_common::msg::Camera::Body] {
        assert!(!r.subscriptions.contains(&keys.camera(camera)), "still reads the native {camera:?} key");
    }
    // Native frames flow, ROS frames do not yet: the arm holds on stale cameras.
    let t0 = Instant::now();
    let stale = wait_for(Duration::from_secs(10), || {
        let r = c.observer.report(Role::AgentArm)?;
        let reasons = r.status["reasons"].to_string();
        (reasons.contains("Wrist camera stale") && reasons.contains("Body camera stale")).then_some(())
    });
    assert!(stale.is_some(), "arm does not report its ROS cameras stale");
    assert!(first_after(&c.observer.arm_targets, t0, |m| m.source == CommandSource::Policy).is_none());

    let mut ros = RosPublisher::connect(&c);
    ros.stream(vec![
        (wrist_key.clone(), cdr_image("bgr8", 3, (32, 24), CdrEndian::Little, 10)),
        (body_pub.clone(), cdr_image("rgba8", 4, (40, 30), CdrEndian::Big, 90)),
    ]);
    let started = Instant::now();
    let drove = wait_for(Duration::from_secs(20), || {
        first_after(&c.observer.arm_targets, started, |m| m.source == CommandSource::Policy)
    });
    assert!(drove.is_some(), "arm never left its camera-stale hold on ROS frames");
    eprintln!("arm driving {:?} after the first ROS frames", drove.unwrap().0 - started);

    // Malformed and unsupported payloads on a ROS key go through the same drop counters.
    let mut truncated = cdr_image("bgr8", 3, (32, 24), CdrEndian::Little, 0);
    truncated.truncate(100);
    ros.put(&wrist_key, truncated);
    ros.put(&wrist_key, cdr_image("16UC1", 2, (8, 8), CdrEndian::Little, 0));
    let counted = wait_for(Duration::from_secs(5), || {
        let r = c.observer.report(Role::AgentArm)?;
        let w = counters(&r, &wrist_key);
        (w[2] >= 1 && w[4] >= 1).then_some((w, counters(&r, &body_sub)))
    });
    let (wrist, body) = counted.expect("bad ROS payloads were not counted as malformed and invalid");
    assert!(wrist[0] > 2 && body[0] > 0, "wrist {wrist:?} body {body:?}");
    assert_eq!(body[1..].iter().sum::<u64>(), 0, "valid big-endian frames were dropped: {body:?}");
    let again = Instant::now();
    assert!(
        wait_for(Duration::from_secs(5), || first_after(&c.observer.arm_targets, again, |m| m.source
            == CommandSource::Policy))
        .is_some(),
        "arm stopped driving after bad payloads"
    );
}

#[test]
fn the_coordinator_and_the_base_take_the_head_camera_from_ros2() {
    let mut c = Cluster::new("ros2head");
    let ns = ros_namespace("ros2head");
    let head_key = format!("{ns}/head/image_raw");
    let config = c.write_file("ros2.toml", &format!("[cameras.head]\nsource = \"ros2\"\ntopic = \"/{head_key}\"\n"));
    let config = config.to_str().unwrap();
    let _rig = c.spawn(RIG, &[]);
    let _coord = c.spawn(COORD, &["--config", config, "--encoder-double", "phases=4"]);
    let _base = c.spawn(BASE, &["--config", config, "--policy-double", "vx=0.2,wz=0.1"]);

    // Without ROS head frames the coordinator publishes no z_t, so the base never drives.
    let missing = wait_for(Duration::from_secs(20), || {
        let r = c.observer.report(Role::Coordinator)?;
        r.status["missing"].to_string().contains("head camera").then_some(r)
    });
    let r = missing.expect("coordinator does not miss its ROS head camera");
    assert!(r.subscriptions.contains(&head_key), "{:?}", r.subscriptions);
    assert!(c.observer.latents.lock().unwrap().is_empty(), "z_t published without a head camera");

    let mut ros = RosPublisher::connect(&c);
    ros.stream(vec![(head_key.clone(), cdr_image("mono8", 1, (33, 17), CdrEndian::Little, 3))]);
    let started = Instant::now();
    let driving = wait_for(Duration::from_secs(20), || {
        first_after(&c.observer.base_cmds, started, |m| m.source == CommandSource::Policy && (m.vx - 0.2).abs() < 1e-6)
    });
    assert!(driving.is_some(), "base never drove from z_t computed with the ROS head camera");
    for role in [Role::Coordinator, Role::AgentBase] {
        let counts = counters(&report(&c, role), &head_key);
        assert!(counts[0] > 0 && counts[1..].iter().sum::<u64>() == 0, "{role}: {counts:?}");
    }
}
