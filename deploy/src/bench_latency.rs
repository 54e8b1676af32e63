//! `falcon bench latency`: z_t publish -> agent-callback latency through the FALCON path (typed publisher,
//! codec, bounded decode + validation, callback) against raw Zenoh pub/sub of the same bytes over the same
//! two sessions, in one run. Two sessions in one process over TCP on 127.0.0.1, so one monotonic clock
//! times both ends. The two paths alternate sample by sample, so whatever else runs on the machine meets both
//! alike, and each mode takes at least 1000 samples per path by default, so a p99 rests on ten of them.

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
    /// Samples per path at 10 Hz (each path publishing at 10 Hz, the two interleaved: 100 s for 1000).
    #[arg(long, default_value_t = 1000)]
    pub slow_samples: usize,
    /// Samples per path at the highest rate (closed loop: next publish when the previous one arrived).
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

/// One path under test: where its arrivals land and how it publishes sample `seq`.
struct Path<'a> {
    sink: &'a Sink,
    send: &'a dyn Fn(u64),
}

/// Publishes `n` samples on each path, the two alternating sample by sample, paced as `pacing` says (at
/// `Hz` each path keeps that rate, a publish every half period in all). Returns each path's latencies, in
/// path order, and the duration.
fn drive(n: usize, pacing: &Pacing, paths: &[Path; 2]) -> ([Vec<u64>; 2], Duration) {
    paths.iter().for_each(|p| drop(p.sink.take()));
    let start = Instant::now();
    for i in 0..n as u64 {
        // Which path goes first swaps every sample, so neither always follows the other.
        let order = if i % 2 == 0 { [0, 1] } else { [1, 0] };
        for (position, path) in order.map(|j| &paths[j]).into_iter().enumerate() {
            let before = path.sink.arrived.load(Ordering::Acquire);
            (path.send)(i);
            match pacing {
                Pacing::Hz(hz) => {
                    let slot = 2 * i + position as u64 + 1;
                    let due = start + Duration::from_secs_f64(slot as f64 / (2.0 * hz));
                    std::thread::sleep(due.saturating_duration_since(Instant::now()));
                }
                Pacing::ClosedLoop => {
                    let deadline = Instant::now() + Duration::from_secs(1);
                    while path.sink.arrived.load(Ordering::Acquire) == before && Instant::now() < deadline {
                        // Yield rather than spin: on a 2-core machine a spinning thread starves Zenoh's own threads.
                        std::thread::yield_now();
                    }
                }
            }
        }
    }
    let elapsed = start.elapsed();
    // Let the last messages land before the samples are read out.
    std::thread::sleep(Duration::from_millis(50));
    ([paths[0].sink.take(), paths[1].sink.take()], elapsed)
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
    let paths = [Path { sink: &raw_sink, send: &send_raw }, Path { sink: &falcon_sink, send: &send_falcon }];
    drive(500, &Pacing::ClosedLoop, &paths); // warm-up

    println!("falcon bench latency: z_t publish -> subscriber callback, {payload_len}-byte payload, TCP 127.0.0.1");
    println!("machine: {}", crate::machine::describe());
    println!("raw Zenoh and FALCON z_t alternate sample by sample; rate is each path's own");
    println!(
        "{:<26} {:>10} {:>10} {:>10} {:>10} {:>9} {:>6}",
        "mode", "rate Hz", "p50 us", "p99 us", "max us", "samples", "lost"
    );
    for (label, n, pacing) in
        [("10 Hz", args.slow_samples, Pacing::Hz(10.0)), ("highest rate", args.fast_samples, Pacing::ClosedLoop)]
    {
        if n < 1000 {
            println!("{label}: {n} samples per path, fewer than 1000: the p99 rests on fewer than ten samples");
        }
        let ([raw, falcon], elapsed) = drive(n, &pacing, &paths);
        let (r, f) = (summarize(&raw, elapsed), summarize(&falcon, elapsed));
        let us = |ns: u64| ns as f64 / 1e3;
        for (name, s, got) in [("raw zenoh", &r, raw.len()), ("falcon z_t", &f, falcon.len())] {
            println!(
                "{:<26} {:>10.0} {:>10.1} {:>10.1} {:>10.1} {:>9} {:>6}",
                format!("{label}, {name}"),
                s.rate_hz,
                us(s.p50),
                us(s.p99),
                us(s.max),
                got,
                n.saturating_sub(got)
            );
        }
        println!(
            "{:<26} overhead ratio p50 {:.2}x, p99 {:.2}x (target: p99 < 1000 us, ratio <= 1.2)",
            label,
            f.p50 as f64 / r.p50.max(1) as f64,
            f.p99 as f64 / r.p99.max(1) as f64
        );
    }
    Ok(())
}
