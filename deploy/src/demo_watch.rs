//! What `falcon demo` measures while the five programs run: every stream's rate as an outside subscriber sees
//! it (a session with the recorder's identity), the coordinator's `z_t` (its phase belief and progress), and,
//! from the programs' introspection, the true phase, the policies' inference times and late chunks, and the
//! simulator's overruns.

use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use falcon_common::msg::{Camera, Latent};
use falcon_common::transport::{Introspection, Node, Subscription};
use falcon_common::Role;
use falcon_eval::PhaseSample;

/// A stream the demo counts, with the rate it should have.
struct Stream {
    name: &'static str,
    key: String,
    nominal_hz: f64,
}

fn streams(node: &Node) -> Vec<Stream> {
    let k = node.keys();
    let camera = |c: Camera| falcon_sim::collect::camera_rate_hz(c) as f64;
    vec![
        Stream { name: "cam/wrist", key: k.camera(Camera::Wrist), nominal_hz: camera(Camera::Wrist) },
        Stream { name: "cam/body", key: k.camera(Camera::Body), nominal_hz: camera(Camera::Body) },
        Stream { name: "cam/head", key: k.camera(Camera::Head), nominal_hz: camera(Camera::Head) },
        Stream { name: "arm/state", key: k.arm_state(), nominal_hz: falcon_sim::bridge::STATE_HZ as f64 },
        Stream { name: "base/state", key: k.base_state(), nominal_hz: falcon_sim::bridge::STATE_HZ as f64 },
        Stream { name: "latent", key: k.latent(), nominal_hz: 10.0 },
        Stream { name: "arm/joint_cmd", key: k.arm_joint_cmd(), nominal_hz: 100.0 },
        Stream { name: "base/cmd", key: k.base_cmd(), nominal_hz: 50.0 },
    ]
}

/// The phase belief of one `z_t` and the true phase the simulator reported last, on the wall clock.
#[derive(Clone)]
struct Trace {
    latents: Vec<(Instant, Latent)>,
    /// (when, episode id, true phase)
    truth: Vec<(Instant, u64, Option<usize>)>,
}

pub struct Watch {
    names: Vec<(&'static str, f64)>,
    arrivals: Arc<Mutex<BTreeMap<&'static str, Vec<Instant>>>>,
    trace: Arc<Mutex<Trace>>,
    _subs: Vec<Subscription>,
    stop: Arc<std::sync::atomic::AtomicBool>,
    poller: Option<std::thread::JoinHandle<Vec<Introspection>>>,
}

impl Watch {
    /// `recorder` is a node with the recorder's identity (it may subscribe to every data key); `tool` queries
    /// introspection every 200 ms until [`Watch::finish`].
    pub fn start(recorder: &Node, tool: Arc<Node>) -> anyhow::Result<Watch> {
        let arrivals: Arc<Mutex<BTreeMap<&'static str, Vec<Instant>>>> = Arc::default();
        let trace = Arc::new(Mutex::new(Trace { latents: Vec::new(), truth: Vec::new() }));
        let mut subs = Vec::new();
        let mut names = Vec::new();
        for s in streams(recorder) {
            let sink = arrivals.clone();
            let name = s.name;
            names.push((s.name, s.nominal_hz));
            if name == "latent" {
                let trace = trace.clone();
                subs.push(recorder.subscribe::<Latent, _>(s.key, move |z| {
                    let now = Instant::now();
                    sink.lock().unwrap().entry(name).or_default().push(now);
                    trace.lock().unwrap().latents.push((now, z));
                })?);
            } else {
                subs.push(recorder.subscribe_raw(s.key, move |_, _| {
                    sink.lock().unwrap().entry(name).or_default().push(Instant::now());
                })?);
            }
        }
        let stop = Arc::new(std::sync::atomic::AtomicBool::new(false));
        let (stop_flag, trace_sink) = (stop.clone(), trace.clone());
        let poller = std::thread::spawn(move || {
            let mut last: Vec<Introspection> = Vec::new();
            while !stop_flag.load(std::sync::atomic::Ordering::Relaxed) {
                if let Ok(reports) = tool.query_introspection(Duration::from_millis(300)) {
                    if let Some(sim) = reports.iter().find(|r| r.role == Role::Simulator.name()) {
                        let episode = sim.status["episode_id"].as_u64().unwrap_or(0);
                        let phase = sim.status["true_phase"].as_u64().map(|p| p as usize);
                        trace_sink.lock().unwrap().truth.push((Instant::now(), episode, phase));
                    }
                    // Each program's latest answer: one that misses a poll (a busy simulator answers after
                    // the 300 ms) keeps its previous report rather than dropping out of the summary.
                    for report in reports {
                        match last.iter_mut().find(|l: &&mut Introspection| l.role == report.role) {
                            Some(slot) => *slot = report,
                            None => last.push(report),
                        }
                    }
                }
                std::thread::sleep(Duration::from_millis(200));
            }
            last
        });
        Ok(Watch { names, arrivals, trace, _subs: subs, stop, poller: Some(poller) })
    }

    /// Stops polling; returns the last introspection reports (the programs' final status).
    pub fn finish(&mut self) -> Vec<Introspection> {
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
        self.poller.take().and_then(|p| p.join().ok()).unwrap_or_default()
    }

    /// Each stream's rate between `from` and `to` against its nominal rate.
    pub fn rates(&self, from: Instant, to: Instant) -> Vec<(&'static str, f64, f64)> {
        let span = to.saturating_duration_since(from).as_secs_f64().max(1e-9);
        let arrivals = self.arrivals.lock().unwrap();
        self.names
            .iter()
            .map(|&(name, nominal)| {
                let n = arrivals.get(name).map_or(0, |v| v.iter().filter(|t| **t >= from && **t <= to).count());
                (name, n as f64 / span, nominal)
            })
            .collect()
    }

    /// The `z_t` received between `from` and `to`, as phase samples in seconds from `from`, each with the true
    /// phase the simulator last reported before it.
    pub fn phases(&self, from: Instant, to: Instant) -> Vec<PhaseSample> {
        let trace = self.trace.lock().unwrap();
        trace
            .latents
            .iter()
            .filter(|(t, _)| *t >= from && *t <= to)
            .map(|(t, z)| PhaseSample {
                time_s: t.duration_since(from).as_secs_f32(),
                rho: z.rho.clone(),
                progress: z.progress,
                true_phase: trace.truth.iter().rev().find(|(when, _, _)| when <= t).and_then(|(_, _, p)| *p),
            })
            .collect()
    }
}

/// The rates table, each with its ratio to nominal.
pub fn print_rates(rates: &[(&str, f64, f64)]) {
    println!("  stream rates seen by an outside subscriber:");
    for (name, hz, nominal) in rates {
        println!("    {name:<14} {hz:>6.1} Hz of {nominal:>5.1} ({:>5.1}%)", 100.0 * hz / nominal);
    }
}

/// The agents' policy timing and the simulator's overruns from the programs' last status.
pub fn print_program_status(reports: &[Introspection]) {
    for role in [Role::AgentArm, Role::AgentBase] {
        if let Some(r) = reports.iter().find(|r| r.role == role.name()) {
            let s = &r.status;
            println!(
                "  {:<11} last inference {:.0} ms, {} chunks, {} actions skipped late (ticks left without one), \
                 {} ticks held for want of an action, {} warm-up ticks before a first action, {} superseded by \
                 re-planning, {} failures, safety {}",
                role.name(),
                s["policy_inference_ms"].as_f64().unwrap_or(f64::NAN),
                s["policy_inferences"],
                s["policy_skipped_late"],
                s["policy_underruns"],
                s["policy_warmup_ticks"],
                s["policy_superseded"],
                s["policy_failures"],
                s["safety"]
            );
        }
    }
    if let Some(r) = reports.iter().find(|r| r.role == Role::Coordinator.name()) {
        let encode_ms = r.status["encode_ms"].as_f64().map_or_else(|| "?".to_string(), |ms| format!("{ms:.1}"));
        println!("  coordinator  {} z_t published, encode {encode_ms} ms", r.status["published"]);
    }
    match reports.iter().find(|r| r.role == Role::Simulator.name()) {
        Some(r) => println!("  simulator    {} realtime overruns", r.status["realtime_overruns"]),
        None => println!("  simulator    overruns unknown: it answered no status query"),
    }
}
