//! `falcon bench policy`: one action-chunk inference (DDIM 10 and DDPM 100 steps) and training samples per
//! second for a policy configuration on this machine, with the fused CPU kernels and without in the same run.

use std::path::PathBuf;
use std::time::Instant;

use candle_core::{DType, Device};
use clap::Args;
use falcon_policy::model::synthetic::TrainingStep;
use falcon_policy::model::{DiffusionPolicy, PolicyConfig, PolicyObs};
use rand::{rngs::StdRng, SeedableRng};

#[derive(Debug, Args)]
pub struct PolicyBenchArgs {
    /// A checkpoint to take the configuration from; default: the shipped configuration for the arm side
    /// (10-D actions, two 64 px cameras cropped to 56).
    #[arg(long)]
    pub checkpoint: Option<PathBuf>,
    #[arg(long, default_value_t = 32)]
    pub batch_size: usize,
    /// Timed repetitions (median reported) after one warm-up.
    #[arg(long, default_value_t = 5)]
    pub runs: usize,
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

fn config(args: &PolicyBenchArgs) -> anyhow::Result<PolicyConfig> {
    Ok(match &args.checkpoint {
        Some(dir) => falcon_policy::Checkpoint::load(dir, &Device::Cpu)?.meta.policy,
        None => falcon_policy::model::synthetic::training_workload_config(),
    })
}

fn obs(cfg: &PolicyConfig, b: usize, rng: &mut StdRng) -> anyhow::Result<PolicyObs> {
    Ok(falcon_policy::model::synthetic::random_obs(cfg, b, rng, &Device::Cpu)?)
}

struct Row {
    ddim_ms: f64,
    ddpm_ms: f64,
    step_ms: f64,
}

fn measure(cfg: &PolicyConfig, args: &PolicyBenchArgs) -> anyhow::Result<Row> {
    let mut rng = StdRng::seed_from_u64(0);
    let (varmap, policy) = DiffusionPolicy::init(cfg, &Device::Cpu)?;
    let one = obs(cfg, 1, &mut rng)?;
    let time = |f: &mut dyn FnMut() -> anyhow::Result<()>| -> anyhow::Result<f64> {
        f()?;
        let mut v = Vec::new();
        for _ in 0..args.runs {
            let t = Instant::now();
            f()?;
            v.push(t.elapsed().as_secs_f64() * 1e3);
        }
        Ok(median(v))
    };
    let ddim_ms = time(&mut || Ok(drop(policy.sample_seeded(&one, 1)?)))?;
    let mut ddpm_cfg = cfg.clone();
    ddpm_cfg.num_inference_steps = cfg.num_train_timesteps;
    let ddpm = DiffusionPolicy::new(candle_nn::VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu), &ddpm_cfg)?;
    let ddpm_ms = time(&mut || Ok(drop(ddpm.sample_seeded(&one, 1)?)))?;
    let mut step = TrainingStep::new(cfg, &varmap, args.batch_size, &mut rng, &Device::Cpu)?;
    let step_ms = time(&mut || Ok(step.run(&policy, &mut rng, 1e-4)?))?;
    Ok(Row { ddim_ms, ddpm_ms, step_ms })
}

pub fn run(args: &PolicyBenchArgs) -> anyhow::Result<()> {
    let cfg = config(args)?;
    let (vm, _) = DiffusionPolicy::init(&cfg, &Device::Cpu)?;
    println!("machine: {}", crate::machine::describe());
    println!(
        "policy: {:.2} M parameters, cameras {:?}, batch {}, median of {} runs",
        falcon_policy::model::param_count(&vm) as f64 / 1e6,
        cfg.cameras.iter().map(|c| format!("{} {}->{}", c.name, c.image_side, c.crop_side)).collect::<Vec<_>>(),
        args.batch_size,
        args.runs
    );
    falcon_kernels::set_fused(false);
    let composed = measure(&cfg, args)?;
    falcon_kernels::set_fused(true);
    let fused = measure(&cfg, args)?;
    let sps = |r: &Row| args.batch_size as f64 / (r.step_ms / 1e3);
    println!("{:<34} {:>12} {:>12} {:>8}", "", "composed", "fused", "ratio");
    let line = |name: &str, a: f64, b: f64, unit: &str| {
        println!("{name:<34} {:>9.1} {unit:<2} {:>9.1} {unit:<2} {:>7.2}x", a, b, a / b);
    };
    line(&format!("chunk inference DDIM {}", cfg.num_inference_steps), composed.ddim_ms, fused.ddim_ms, "ms");
    line(&format!("chunk inference DDPM {}", cfg.num_train_timesteps), composed.ddpm_ms, fused.ddpm_ms, "ms");
    line(&format!("train step, batch {}", args.batch_size), composed.step_ms, fused.step_ms, "ms");
    println!(
        "{:<34} {:>9.1}    {:>9.1}    {:>7.2}x",
        "training samples/s",
        sps(&composed),
        sps(&fused),
        sps(&fused) / sps(&composed)
    );
    println!("GPU: this build is CPU-only (candle's `cuda` feature is not enabled).");
    Ok(())
}
