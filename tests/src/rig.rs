//! The test rig's streams: synthetic cameras and states at the paper's rates, an optional stand-in `z_t`
//! source, and a garbage generator that attacks every key.

use std::time::{Duration, Instant};

use falcon_common::codec::SCHEMA_VERSION;
use falcon_common::msg::*;
use falcon_common::transport::Node;
use rand::{Rng, SeedableRng};
use zenoh::Wait;

pub fn camera_frame(camera: Camera, seq: u64, stamp_ns: u64, side: u32) -> CameraFrame {
    let shade = (seq % 256) as u8;
    let rgb8 = (0..side * side).flat_map(|i| [shade, (i % 251) as u8, camera as u8 * 80]).collect();
    CameraFrame { camera, seq, stamp_ns, width: side, height: side, rgb8 }
}

pub fn arm_state(seq: u64, stamp_ns: u64) -> ArmState {
    ArmState {
        seq,
        stamp_ns,
        ee_pose: Pose { position: [0.30, 0.0, 0.25], orientation: [0.0, 0.0, 0.0, 1.0] },
        joint_positions: [0.0, -0.6, 1.2, 0.0, 0.6, 0.0],
        gripper: 0.06,
    }
}

pub fn base_state(seq: u64, stamp_ns: u64) -> BaseState {
    BaseState {
        seq,
        stamp_ns,
        velocity: [0.0; 3],
        pitch: 0.0,
        height: 0.30,
        projected_gravity: [0.0, 0.0, -1.0],
        angular_velocity: [0.0; 3],
        joint_positions: [0.0, 0.8, -1.5, 0.0, 0.8, -1.5, 0.0, 0.8, -1.5, 0.0, 0.8, -1.5],
        joint_velocities: [0.0; LEG_JOINTS],
    }
}

pub fn latent(seq: u64, stamp_ns: u64) -> Latent {
    Latent {
        seq,
        stamp_ns,
        task_id: "t1".into(),
        model_hash: "test-rig".into(),
        h: (0..LATENT_DIM).map(|i| ((i as u64 + seq) % 17) as f32 / 17.0).collect(),
        rho: vec![0.25; 4],
        progress: (seq % 100) as f32 / 100.0,
    }
}

/// A periodic stream: due when its period has elapsed.
struct Every {
    period: Duration,
    next: Instant,
}

impl Every {
    fn hz(hz: f64) -> Self {
        Self { period: Duration::from_secs_f64(1.0 / hz), next: Instant::now() }
    }
    fn due(&mut self, now: Instant) -> bool {
        if now >= self.next {
            self.next += self.period;
            if self.next < now {
                self.next = now + self.period;
            }
            true
        } else {
            false
        }
    }
}

pub struct RigOptions {
    pub sensors: bool,
    /// Stop publishing this camera after the given time (a stalled camera driver).
    pub stall: Option<(Camera, Duration)>,
    pub latent_hz: Option<f64>,
    pub image_side: u32,
}

/// Publishes sensors (wrist/head 15 Hz, body 60 Hz, states 50 Hz) and optionally `z_t` until `stop()`.
pub fn run_streams(node: &Node, opts: &RigOptions, stop: impl Fn() -> bool) -> anyhow::Result<()> {
    let keys = node.keys().clone();
    let clock = node.clock().clone();
    let cams: Vec<_> = Camera::ALL
        .iter()
        .map(|&c| {
            Ok((
                c,
                node.publisher::<CameraFrame>(keys.camera(c))?,
                Every::hz(if c == Camera::Body { 60.0 } else { 15.0 }),
            ))
        })
        .collect::<anyhow::Result<_>>()?;
    let mut cams = cams;
    let arm_pub = node.publisher::<ArmState>(keys.arm_state())?;
    let base_pub = node.publisher::<BaseState>(keys.base_state())?;
    let latent_pub = node.publisher::<Latent>(keys.latent())?;
    let mut states = Every::hz(50.0);
    let mut z = opts.latent_hz.map(Every::hz);
    let mut seq = 0u64;
    let started = Instant::now();
    while !stop() {
        let now = Instant::now();
        let stamp = clock.now_ns();
        seq += 1;
        if opts.sensors {
            for (camera, publisher, every) in cams.iter_mut() {
                let stalled = opts.stall.is_some_and(|(c, after)| c == *camera && started.elapsed() >= after);
                if every.due(now) && !stalled {
                    publisher.put(&camera_frame(*camera, seq, stamp, opts.image_side))?;
                }
            }
            if states.due(now) {
                arm_pub.put(&arm_state(seq, stamp))?;
                base_pub.put(&base_state(seq, stamp))?;
            }
        }
        if let Some(every) = z.as_mut() {
            if every.due(now) {
                latent_pub.put(&latent(seq, stamp))?;
            }
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    Ok(())
}

/// Hostile payloads: random bytes, valid headers with random bodies, wrong versions, wrong kinds,
/// structurally valid messages with NaN, and oversized blobs.
pub fn garbage(rng: &mut impl Rng, valid: &[u8]) -> Vec<u8> {
    match rng.random_range(0..6) {
        0 => (0..rng.random_range(0..512)).map(|_| rng.random()).collect(),
        1 => {
            let mut b = vec![b'F', b'Z'];
            b.extend_from_slice(&SCHEMA_VERSION.to_le_bytes());
            b.push(rng.random_range(0..16));
            b.extend((0..rng.random_range(0..4096)).map(|_| rng.random::<u8>()));
            b
        }
        2 => {
            let mut b = valid.to_vec();
            b[2..4].copy_from_slice(&(SCHEMA_VERSION + 1).to_le_bytes());
            b
        }
        3 => {
            let mut b = valid.to_vec();
            for _ in 0..4 {
                let i = rng.random_range(0..b.len());
                b[i] = rng.random();
            }
            b
        }
        4 => {
            // A latent-shaped payload full of NaN: decodes, must fail validation.
            let mut b = valid.to_vec();
            if b.len() > 64 {
                for chunk in b[40..].chunks_mut(4).take(32) {
                    if chunk.len() == 4 {
                        chunk.copy_from_slice(&f32::NAN.to_le_bytes());
                    }
                }
            }
            b
        }
        _ => vec![0xAB; 9 << 20],
    }
}

/// Sends garbage on every data key of the robot for `duration` at about `rate_hz` payloads per key.
pub fn run_garbage(node: &Node, duration: Duration, rate_hz: f64, seed: u64) -> anyhow::Result<u64> {
    let keys = node.keys().clone();
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    let valid = falcon_common::encode(&latent(1, 1))?;
    let publishers = keys
        .data_keys()
        .into_iter()
        .map(|k| node.session().declare_publisher(k).wait().map_err(|e| anyhow::anyhow!("{e}")))
        .collect::<anyhow::Result<Vec<_>>>()?;
    let start = Instant::now();
    let mut sent = 0;
    let period = Duration::from_secs_f64(1.0 / rate_hz);
    while start.elapsed() < duration {
        for p in &publishers {
            let bytes = garbage(&mut rng, &valid);
            // Oversized blobs are rare so the flood stays within what loopback carries.
            if bytes.len() > (1 << 20) && rng.random_range(0..20) != 0 {
                continue;
            }
            p.put(bytes).wait().map_err(|e| anyhow::anyhow!("{e}"))?;
            sent += 1;
        }
        std::thread::sleep(period);
    }
    Ok(sent)
}
