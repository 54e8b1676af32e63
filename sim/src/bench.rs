//! `falcon-sim bench`: simulator throughput on one thread, in world steps per second and as a multiple of real
//! time (one world step = 10 ms simulated). The same expert episodes run three ways in one process:
//!
//! 1. world + experts + arm drivers (IK), no rendering: the baseline;
//! 2. the same with the tri-camera rig rendering at its rates (wrist and head 15 Hz, body 60 Hz);
//! 3. the same, also encoding every stream and writing the MCAP file (the `falcon collect` path).

use std::fmt;
use std::time::Instant;

use falcon_common::config::FalconConfig;
use falcon_common::msg::Camera;
use falcon_common::Keys;

use crate::collect::{camera_rate_hz, record_episode, RigRenderer};
use crate::episode::{run_experts_observed, Tick};
use crate::sim::{EpisodeSpec, DT};
use crate::task::TaskDef;

#[derive(Debug, Clone)]
pub struct BenchOptions {
    pub task: String,
    pub region: String,
    pub episodes: u64,
    pub image_size: u32,
    /// Also time the recording path (encode + MCAP write into a temporary directory).
    pub record: bool,
}

impl Default for BenchOptions {
    fn default() -> Self {
        Self { task: "t2".into(), region: "center".into(), episodes: 5, image_size: 96, record: true }
    }
}

#[derive(Debug, Clone)]
pub struct BenchRow {
    pub name: String,
    pub steps: u64,
    pub wall_s: f64,
}

impl BenchRow {
    pub fn steps_per_s(&self) -> f64 {
        self.steps as f64 / self.wall_s.max(1e-9)
    }

    /// Simulated seconds per wall second.
    pub fn real_time_factor(&self) -> f64 {
        self.steps_per_s() * DT as f64
    }
}

#[derive(Debug, Clone)]
pub struct BenchReport {
    pub machine: String,
    pub options: BenchOptions,
    pub rows: Vec<BenchRow>,
    /// Mean render time per frame for each camera (indexed like [`Camera::ALL`]), milliseconds.
    pub ms_per_frame: [f64; 3],
    pub frames: [u64; 3],
}

/// The machine the figures come from: CPU model (from /proc/cpuinfo) and core count.
pub fn machine() -> String {
    let cpu = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines().find(|l| l.starts_with("model name")).and_then(|l| l.split(':').nth(1)).map(|m| m.trim().into())
        })
        .unwrap_or_else(|| "unknown CPU".to_string());
    let cores = std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1);
    format!("{cpu}, {cores} cores ({} {})", std::env::consts::OS, std::env::consts::ARCH)
}

pub fn run(options: &BenchOptions, config: &FalconConfig) -> anyhow::Result<BenchReport> {
    let task = TaskDef::load(&options.task)?;
    task.region(&options.region)?;
    let specs: Vec<EpisodeSpec> = (0..options.episodes)
        .map(|seed| EpisodeSpec { task: task.clone(), region: options.region.clone(), seed })
        .collect();
    let steps_of = |duration_s: f32| (duration_s / DT).round() as u64;
    let mut rows = Vec::new();

    // 1. Baseline: no observer at all.
    let started = Instant::now();
    let mut steps = 0;
    for spec in &specs {
        steps += steps_of(run_experts_observed(spec, config, None)?.duration_s);
    }
    rows.push(BenchRow {
        name: "world + experts + IK, no cameras".into(),
        steps,
        wall_s: started.elapsed().as_secs_f64(),
    });

    // 2. With the rig rendering at its rates (frames are checksummed so no work is optimised away).
    let (mut frames, mut render_s, mut checksum) = ([0u64; 3], [0f64; 3], 0u64);
    let started = Instant::now();
    let mut steps = 0;
    for spec in &specs {
        let mut rig = RigRenderer::new(options.image_size);
        let mut observe = |tick: &Tick| {
            for frame in rig.render_due(tick.world, tick.stamp_ns) {
                checksum = checksum.wrapping_add(frame.rgb8.iter().step_by(97).map(|&b| b as u64).sum::<u64>());
            }
            Ok(())
        };
        steps += steps_of(run_experts_observed(spec, config, Some(&mut observe))?.duration_s);
        for i in 0..3 {
            frames[i] += rig.frames[i];
            render_s[i] += rig.render_s[i];
        }
    }
    let wall_s = started.elapsed().as_secs_f64();
    std::hint::black_box(checksum);
    let size = options.image_size;
    let rates = Camera::ALL.map(|c| format!("{} {} Hz", c.name(), camera_rate_hz(c))).join(", ");
    rows.push(BenchRow { name: format!("+ cameras {size}x{size} ({rates})"), steps, wall_s });

    // 3. The recording path (the recorded run only; `record_episode` learns the outcome first, untimed).
    if options.record {
        let dir = std::env::temp_dir().join(format!("falcon-sim-bench-{}", std::process::id()));
        std::fs::create_dir_all(&dir)?;
        let keys = Keys::new(&config.robot)?;
        let (mut steps, mut wall_s) = (0, 0.0);
        for (i, spec) in specs.iter().enumerate() {
            let e = record_episode(spec, i as u64, &dir, size, &keys, config, Default::default())?;
            steps += steps_of(e.report.duration_s);
            wall_s += e.wall_s;
        }
        let _ = std::fs::remove_dir_all(&dir);
        rows.push(BenchRow { name: "+ encode + MCAP write (falcon collect)".into(), steps, wall_s });
    }

    let ms_per_frame = std::array::from_fn(|i| if frames[i] == 0 { 0.0 } else { 1e3 * render_s[i] / frames[i] as f64 });
    Ok(BenchReport { machine: machine(), options: options.clone(), rows, ms_per_frame, frames })
}

impl fmt::Display for BenchReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let o = &self.options;
        writeln!(f, "machine: {}", self.machine)?;
        writeln!(
            f,
            "falcon-sim bench: {} {} x {} expert episodes, single thread, 1 step = {} ms simulated",
            o.task,
            o.region,
            o.episodes,
            (DT * 1e3).round()
        )?;
        writeln!(f, "  {:<62} {:>8} {:>11} {:>10}", "", "steps", "steps/s", "x realtime")?;
        for r in &self.rows {
            writeln!(f, "  {:<62} {:>8} {:>11.0} {:>9.1}x", r.name, r.steps, r.steps_per_s(), r.real_time_factor())?;
        }
        let per: Vec<String> = Camera::ALL
            .iter()
            .enumerate()
            .map(|(i, c)| format!("{} {:.3} ms ({} frames)", c.name(), self.ms_per_frame[i], self.frames[i]))
            .collect();
        writeln!(f, "  render time per frame: {}", per.join(", "))
    }
}
