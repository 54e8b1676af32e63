//! Runs training steps of the shipped policy on random data (the `falcon bench kernels` workload), for
//! profiling with `perf record`: `cargo run --release -p falcon-policy --example train_step -- 20`.

use candle_core::Device;
use falcon_policy::model::synthetic::TrainingStep;
use falcon_policy::model::DiffusionPolicy;
use rand::rngs::StdRng;
use rand::SeedableRng;

fn main() -> anyhow::Result<()> {
    let steps: usize = std::env::args().nth(1).map(|s| s.parse()).transpose()?.unwrap_or(10);
    let cfg = falcon_policy::model::synthetic::training_workload_config();
    falcon_kernels::allocator::tune_for_tensors();
    let dev = Device::Cpu;
    let mut rng = StdRng::seed_from_u64(0);
    let (varmap, policy) = DiffusionPolicy::init(&cfg, &dev)?;
    let mut step = TrainingStep::new(&cfg, &varmap, 32, &mut rng, &dev)?;
    let mut times = Vec::new();
    let cpu0 = cpu_ms();
    for _ in 0..steps {
        let t = std::time::Instant::now();
        step.run(&policy, &mut rng, 1e-5)?;
        times.push(t.elapsed().as_secs_f64() * 1e3);
    }
    let cpu = (cpu_ms() - cpu0) / steps as f64;
    times.sort_by(f64::total_cmp);
    println!(
        "{} params, {steps} steps, median {:.1} ms wall, {cpu:.0} ms CPU per step",
        falcon_policy::model::param_count(&varmap),
        times[steps / 2]
    );
    Ok(())
}

/// User + system CPU time of this process (all threads), from /proc/self/stat: less disturbed by other load
/// than wall time when comparing changes.
fn cpu_ms() -> f64 {
    let stat = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    let fields: Vec<&str> = stat.rsplit(')').next().unwrap_or("").split_whitespace().collect();
    let ticks: f64 = fields.get(11..13).map_or(0.0, |f| f.iter().filter_map(|v| v.parse::<f64>().ok()).sum());
    ticks * 10.0 // USER_HZ = 100
}
