//! `falcon bench latency`: z_t publish -> agent-callback latency through the FALCON path (typed publisher,
//! codec, bounded decode + validation, callback) against raw Zenoh pub/sub of the same bytes over the same
//! two sessions, in one run. Two sessions in one process over TCP on 127.0.0.1, so one monotonic clock
//! times both ends.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use falcon_common::config::{FalconConfig, ZenohMode};
use falcon_common::msg::{Latent, LATENT_DIM};
use falcon_common::rate::percentile;
use falcon_common::transport::Node;
use falcon_common::{Clock, Role};
use zenoh::qos::{CongestionControl, Priority};
use zenoh::Wait;

#[derive(Debug, Clone, clap::Args)]
pub struct LatencyArgs {
    /// Samples per mode at 10 Hz.
    #[arg(long, default_value_t = 100)]
    pub slow_samples: usize,
    /// Samples per mode at the highest rate (closed loop: next publish when the previous one arrived).
    #[arg(long, default_value_t = 5000)]
    pub fast_samples: usize,
    /// Localhost TCP port for the two sessions.
    #[arg(long, default_value_t = 47447)]
    pub port: u16,
}

fn latent(seq: u64, stamp_ns: u64) -> Latent {
    Latent {
        seq,
        stamp_ns,
        task_id: "t1".into(),
        model_hash: "0123456789abcdef0123456789abcdef".into(),
        h: (0..LATENT_DIM).map(|i| (i as f32 * 0.37).sin()).collect(),
        rho: vec![0.1, 0.2, 0.3, 0.4],
        progress: 0.42,
    }
}

struct Summary {
    p50: u64,
    p99: u64,
    max: u64,
    rate_hz: f64,
}

fn summarize(samples_ns: &[u64], elapsed: Duration) -> Summary {
    Summary {
        p50: percentile(samples_ns, 0.5),
        p99: percentile(samples_ns, 0.99),
        max: percentile(samples_ns, 1.0),
        rate_hz: samples_ns.len() as f64 / elapsed.as_secs_f64(),
    }
}

/// Receiver side state shared with the callbacks: arrival count and latencies.
#[derive(Default)]
struct Sink {
    arrived: AtomicU64,
    latencies: Mutex<Vec<u64>>,
}

impl Sink {
    fn record(&self, sent_ns: u64, base: Instant) {
        let now = base.elapsed().as_nanos() as u64;
        self.latencies.lock().unwrap().push(now.saturating_sub(sent_ns));
        self.arrived.fetch_add(1, Ordering::Release);
    }
    fn take(&self) -> Vec<u64> {
        std::mem::take(&mut *self.latencies.lock().unwrap())
    }
}

enum Pacing {
    Hz(f64),
    ClosedLoop,
}

/// Publishes `n` messages with `send(seq)` and waits for each per the pacing; returns latencies and duration.
fn drive(n: usize, pacing: &Pacing, sink: &Sink, mut send: impl FnMut(u64)) -> (Vec<u64>, Duration) {
    sink.take();
    let start = Instant::now();
    for i in 0..n as u64 {
        let before = sink.arrived.load(Ordering::Acquire);
        send(i);
        match pacing {
            Pacing::Hz(hz) => {
                let due = start + Duration::from_secs_f64((i + 1) as f64 / hz);
                std::thread::sleep(due.saturating_duration_since(Instant::now()));
            }
            Pacing::ClosedLoop => {
                let deadline = Instant::now() + Duration::from_secs(1);
                while sink.arrived.load(Ordering::Acquire) == before && Instant::now() < deadline {
                    // Yield rather than spin: on a 2-core machine a spinning thread starves Zenoh's own threads.
                    std::thread::yield_now();
                }
            }
        }
    }
    let elapsed = start.elapsed();
    // Let the last messages land before the block is read out.
    std::thread::sleep(Duration::from_millis(50));
    (sink.take(), elapsed)
}

pub fn run(args: &LatencyArgs) -> anyhow::Result<()> {
    let endpoint = format!("tcp/127.0.0.1:{}", args.port);
    let mut pub_cfg = FalconConfig { robot: "bench".into(), ..FalconConfig::default() };
    pub_cfg.zenoh.mode = ZenohMode::Peer;
    pub_cfg.zenoh.listen = vec![endpoint.clone()];
    let mut sub_cfg = pub_cfg.clone();
    sub_cfg.zenoh.listen = vec![];
    sub_cfg.zenoh.connect = vec![endpoint];
    let publisher_node = Node::open(&pub_cfg, Role::Coordinator, Clock::Wall)?;
    let subscriber_node = Node::open(&sub_cfg, Role::AgentArm, Clock::Wall)?;
    let base = Instant::now();

    // FALCON path: the same typed publisher and subscriber the coordinator and agents use.
    let falcon_sink = Arc::new(Sink::default());
    let latent_pub = publisher_node.publisher::<Latent>(publisher_node.keys().latent())?;
    let sink = falcon_sink.clone();
    let _falcon_sub =
        subscriber_node.subscribe(subscriber_node.keys().latent(), move |z: Latent| sink.record(z.stamp_ns, base))?;

    // Raw path: same sessions, same QoS, the same bytes, no codec.
    let raw_key = "falcon/bench/raw";
    let raw_sink = Arc::new(Sink::default());
    let raw_pub = publisher_node
        .session()
        .declare_publisher(raw_key)
        .congestion_control(CongestionControl::Drop)
        .priority(Priority::InteractiveHigh)
        .express(true)
        .wait()
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let sink = raw_sink.clone();
    let _raw_sub = subscriber_node
        .session()
        .declare_subscriber(raw_key)
        .callback(move |s| {
            let b = s.payload().to_bytes();
            let sent = u64::from_le_bytes(b[..8].try_into().unwrap_or([0; 8]));
            sink.record(sent, base);
        })
        .wait()
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let payload_len = falcon_common::encode(&latent(0, 0))?.len();
    std::thread::sleep(Duration::from_millis(500)); // let the link and declarations settle

    // The message exists before the clock starts in both paths, as it does in the coordinator; the FALCON
    // path then pays for encoding (and the receiver for decoding and validation), the raw path does not.
    let template = latent(0, 0);
    let send_falcon = |i: u64| {
        let mut z = template.clone();
        z.seq = i;
        z.stamp_ns = base.elapsed().as_nanos() as u64;
        latent_pub.put(&z).expect("publish");
    };
    let raw_bytes = falcon_common::encode(&template)?;
    let send_raw = |_: u64| {
        let mut bytes = raw_bytes.clone();
        bytes[..8].copy_from_slice(&(base.elapsed().as_nanos() as u64).to_le_bytes());
        raw_pub.put(bytes).wait().expect("publish");
    };
    // Warm-up both paths.
    drive(500, &Pacing::ClosedLoop, &falcon_sink, send_falcon);
    drive(500, &Pacing::ClosedLoop, &raw_sink, send_raw);

    println!("falcon bench latency: z_t publish -> subscriber callback, {payload_len}-byte payload, TCP 127.0.0.1");
    println!("machine: {}", crate::machine::describe());
    println!("{:<22} {:>10} {:>10} {:>10} {:>10} {:>9}", "mode", "rate Hz", "p50 us", "p99 us", "max us", "samples");
    for (label, n, pacing) in
        [("10 Hz", args.slow_samples, Pacing::Hz(10.0)), ("highest rate", args.fast_samples, Pacing::ClosedLoop)]
    {
        // Alternate blocks so drift on the machine affects both paths alike.
        let (mut raw, mut falcon) = (Vec::new(), Vec::new());
        let (mut raw_t, mut falcon_t) = (Duration::ZERO, Duration::ZERO);
        let blocks = 20;
        for _ in 0..blocks {
            let (r, t) = drive(n / blocks, &pacing, &raw_sink, send_raw);
            raw.extend(r);
            raw_t += t;
            let (f, t) = drive(n / blocks, &pacing, &falcon_sink, send_falcon);
            falcon.extend(f);
            falcon_t += t;
        }
        let (r, f) = (summarize(&raw, raw_t), summarize(&falcon, falcon_t));
        let us = |ns: u64| ns as f64 / 1e3;
        for (name, s, count) in [("raw zenoh", &r, raw.len()), ("falcon z_t", &f, falcon.len())] {
            println!(
                "{:<22} {:>10.0} {:>10.1} {:>10.1} {:>10.1} {:>9}",
                format!("{label}, {name}"),
                s.rate_hz,
                us(s.p50),
                us(s.p99),
                us(s.max),
                count
            );
        }
        println!(
            "{:<22} overhead ratio p50 {:.2}x, p99 {:.2}x (target: p99 < 1000 us, ratio <= 1.2)",
            label,
            f.p50 as f64 / r.p50.max(1) as f64,
            f.p99 as f64 / r.p99.max(1) as f64
        );
    }
    Ok(())
}
