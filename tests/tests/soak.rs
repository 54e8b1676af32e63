//! Soak test (issue #5, item 7), outside the default run:
//!
//! ```text
//! FALCON_SOAK_SECS=600 cargo test -p falcon-tests --release --test soak -- --ignored --nocapture
//! ```
//!
//! The simulator (realtime, 96 px cameras), the coordinator, both agents and the recorder run at their full
//! rates. Every 10 s each process's RSS and CPU and the `z_t` latency (the coordinator's publish stamp to this
//! process's receipt, through the router) are sampled and printed; at the end memory growth must be bounded
//! and the latency p99 must not trend up.

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use falcon_common::clock::wall_ns;
use falcon_common::msg::Latent;
use falcon_common::Role;
use falcon_tests::faults_support::*;
use falcon_tests::harness::{wait_for, Cluster, Proc};

const SAMPLE_EVERY: Duration = Duration::from_secs(10);

/// One 10 s window.
struct Row {
    at_s: f64,
    rss_mb: Vec<f64>,
    cpu_pct: Vec<f64>,
    z_count: usize,
    z_p50_ms: f64,
    z_p99_ms: f64,
    z_max_ms: f64,
}

fn percentile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    sorted[((sorted.len() - 1) as f64 * q).round() as usize]
}

fn mean(values: impl Iterator<Item = f64>) -> f64 {
    let v: Vec<f64> = values.collect();
    v.iter().sum::<f64>() / v.len() as f64
}

fn soak_secs() -> u64 {
    match std::env::var("FALCON_SOAK_SECS") {
        Ok(v) => v.parse().unwrap_or_else(|_| panic!("FALCON_SOAK_SECS must be whole seconds, got `{v}`")),
        Err(_) => 600,
    }
}

#[test]
#[ignore = "soak: run with --ignored; FALCON_SOAK_SECS sets the duration (default 600)"]
fn every_program_at_full_rates_keeps_memory_and_latency_flat() {
    let secs = soak_secs();
    assert!(secs >= 40, "FALCON_SOAK_SECS must be at least 40 (four 10 s samples), got {secs}");
    let mut c = Cluster::new("soak");
    let out = c.dir.join("recordings");
    // Hundreds of MB over a long soak: deleted however the test ends.
    let _cleanup = RemoveOnDrop(out.clone());

    let recorder = spawn_recorder(&mut c, &out);
    let episode_key = c.observer.node.keys().episode();
    let ready = wait_for(Duration::from_secs(15), || {
        c.observer.report(Role::Recorder).filter(|r| r.subscriptions.contains(&episode_key))
    });
    assert!(ready.is_some(), "the recorder never came up");
    let sim = spawn_sim(&mut c, 1000, 96);
    let coord = spawn_coordinator(&mut c);
    let (arm, base) = spawn_agents(&mut c, &[]);
    assert!(both_driving(&c, Instant::now(), Duration::from_secs(30)), "agents never drove");

    let latencies: Arc<Mutex<Vec<f64>>> = Arc::default();
    let _z = {
        let sink = latencies.clone();
        c.observer
            .node
            .subscribe(c.observer.node.keys().latent(), move |z: Latent| {
                sink.lock().unwrap().push(wall_ns().saturating_sub(z.stamp_ns) as f64 / 1e6);
            })
            .unwrap()
    };
    let mut procs: Vec<Proc> = vec![sim, coord, arm, base, recorder];
    let names = ["sim", "coordinator", "agent-arm", "agent-base", "recorder"];

    let header: String = names.iter().map(|n| format!(" {n:>11} MB   %CPU")).collect();
    eprintln!("  t(s){header}   z_t n   p50 ms  p99 ms  max ms");
    let start = Instant::now();
    let mut last = (start, procs.iter_mut().map(sample_proc).collect::<Vec<_>>());
    latencies.lock().unwrap().clear();
    let mut rows = Vec::new();
    while start.elapsed() < Duration::from_secs(secs) {
        std::thread::sleep(SAMPLE_EVERY.saturating_sub(last.0.elapsed()));
        let now = Instant::now();
        let samples: Vec<_> = procs.iter_mut().map(sample_proc).collect();
        let dt = (now - last.0).as_secs_f64();
        let mut z = std::mem::take(&mut *latencies.lock().unwrap());
        z.sort_by(f64::total_cmp);
        let row = Row {
            at_s: (now - start).as_secs_f64(),
            rss_mb: samples.iter().map(|s| s.rss_mb).collect(),
            cpu_pct: samples.iter().zip(&last.1).map(|(s, l)| (s.cpu_s - l.cpu_s) / dt * 100.0).collect(),
            z_count: z.len(),
            z_p50_ms: percentile(&z, 0.5),
            z_p99_ms: percentile(&z, 0.99),
            z_max_ms: z.last().copied().unwrap_or(f64::NAN),
        };
        let cells: String = row.rss_mb.iter().zip(&row.cpu_pct).map(|(m, p)| format!(" {m:14.1} {p:6.1}")).collect();
        eprintln!(
            "{:6.0}{cells} {:7} {:8.2} {:7.2} {:7.2}",
            row.at_s, row.z_count, row.z_p50_ms, row.z_p99_ms, row.z_max_ms
        );
        rows.push(row);
        last = (now, samples);
    }

    let files: Vec<_> = std::fs::read_dir(&out).map(|d| d.flatten().collect()).unwrap_or_default();
    let bytes: u64 = files.iter().filter_map(|f| f.metadata().ok()).map(|m| m.len()).sum();
    eprintln!("recorder: {} episode files, {:.1} MB", files.len(), bytes as f64 / 1e6);
    assert!(!files.is_empty(), "the recorder wrote nothing");
    assert!(rows.iter().all(|r| r.z_count > 0), "z_t stopped flowing in some window");

    let quarter = (rows.len() / 4).max(1);
    let (first, tail) = (&rows[..quarter], &rows[rows.len() - quarter..]);
    for (i, name) in names.iter().enumerate() {
        let (early, late) = (mean(first.iter().map(|r| r.rss_mb[i])), mean(tail.iter().map(|r| r.rss_mb[i])));
        eprintln!("{name:12} RSS first quarter {early:7.1} MB, last quarter {late:7.1} MB");
        assert!(late < early * 1.2 + 20.0, "{name} memory grew from {early:.1} MB to {late:.1} MB");
    }
    let (early, late) = (mean(first.iter().map(|r| r.z_p99_ms)), mean(tail.iter().map(|r| r.z_p99_ms)));
    eprintln!("z_t latency p99: first quarter {early:.2} ms, last quarter {late:.2} ms");
    assert!(late <= early * 1.5 + 5.0, "z_t latency p99 trends up: {early:.2} ms -> {late:.2} ms");
    for p in procs.iter_mut() {
        assert!(p.is_running(), "{} died during the soak:\n{}", p.name, p.log_tail());
    }
}
