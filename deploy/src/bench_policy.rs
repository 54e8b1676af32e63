//! `falcon bench policy`: one action-chunk inference (DDIM with the checkpoint's steps, and DDPM over every
//! training timestep) and training samples per second, for the shipped checkpoints' configurations and input
//! sizes (cameras, image and crop sides, horizons, as their `policy.json` gives them) on this machine, with
//! the composed candle ops and with the fused CPU kernels, in rounds that alternate between the two.

use std::path::PathBuf;

use candle_core::{DType, Device};
use candle_nn::VarBuilder;
use clap::Args;
use falcon_kernels::timing::{median, median_ms};
use falcon_kernels::{with_mode, Mode};
use falcon_policy::checkpoint::WEIGHTS_FILE;
use falcon_policy::model::synthetic::{random_obs, TrainingStep};
use falcon_policy::model::{DiffusionPolicy, PolicyConfig};
use falcon_policy::Checkpoint;
use rand::{rngs::StdRng, SeedableRng};

#[derive(Debug, Args)]
pub struct PolicyBenchArgs {
    /// Checkpoint folders to take the configuration, the weights and the input sizes from (repeatable).
    #[arg(long = "checkpoint", default_values = ["models/t1/arm", "models/t1/base"])]
    pub checkpoints: Vec<PathBuf>,
    /// Training batch size; default: the one each checkpoint was trained with.
    #[arg(long)]
    pub batch_size: Option<usize>,
    /// Timed repetitions per measurement and round (median reported) after one warm-up.
    #[arg(long, default_value_t = 5)]
    pub runs: usize,
    /// Rounds, each timing every measurement composed and fused (which goes first alternates): load that
    /// comes and goes on the machine then shows as spread between rounds, not as a ratio.
    #[arg(long, default_value_t = 3)]
    pub rounds: usize,
}

/// The three measurements, in milliseconds.
const MEASUREMENTS: usize = 3;

/// One checkpoint's models, built once and timed in both modes.
struct Workload {
    cfg: PolicyConfig,
    /// The checkpoint's model as the agents load it (frozen weights, DDIM steps of the config).
    inference: DiffusionPolicy,
    /// The same weights sampling with DDPM over every training timestep.
    ddpm: DiffusionPolicy,
    /// A freshly initialised model of the configuration, as `train-policy` starts one, and its step.
    trainee: DiffusionPolicy,
    step: TrainingStep,
    params: usize,
    batch: usize,
}

impl Workload {
    fn load(dir: &std::path::Path, batch_size: Option<usize>) -> anyhow::Result<Self> {
        let dev = Device::Cpu;
        let ckpt = Checkpoint::load(dir, &dev)?;
        let cfg = ckpt.meta.policy.clone();
        let mut ddpm_cfg = cfg.clone();
        ddpm_cfg.num_inference_steps = cfg.num_train_timesteps;
        let weights = candle_core::safetensors::load(dir.join(WEIGHTS_FILE), &dev)?;
        let ddpm = DiffusionPolicy::new(VarBuilder::from_tensors(weights, DType::F32, &dev), &ddpm_cfg)?;
        let batch = batch_size.unwrap_or(ckpt.meta.training.batch_size).max(1);
        let (varmap, trainee) = DiffusionPolicy::init(&cfg, &dev)?;
        let step = TrainingStep::new(&cfg, &varmap, batch, &mut StdRng::seed_from_u64(0), &dev)?;
        let params = falcon_policy::model::param_count(&varmap);
        Ok(Self { cfg, inference: ckpt.model, ddpm, trainee, step, params, batch })
    }

    /// Median milliseconds of DDIM inference, DDPM inference and a training step, in the thread's mode.
    fn measure(&mut self, runs: usize, rng: &mut StdRng) -> anyhow::Result<[f64; MEASUREMENTS]> {
        let one = random_obs(&self.cfg, 1, rng, &Device::Cpu)?;
        let ddim = median_ms(runs, || self.inference.sample_seeded(&one, 1).map(drop))?;
        let ddpm = median_ms(runs, || self.ddpm.sample_seeded(&one, 1).map(drop))?;
        let step = median_ms(runs, || self.step.run(&self.trainee, rng, 1e-4))?;
        Ok([ddim, ddpm, step])
    }
}

fn describe(dir: &std::path::Path, w: &Workload) -> String {
    let cfg = &w.cfg;
    let cameras: Vec<String> =
        cfg.cameras.iter().map(|c| format!("{} {} px cropped to {}", c.name, c.image_side, c.crop_side)).collect();
    format!(
        "{}: {:.2} M parameters, cameras {}, observation horizon {}, prediction horizon {}, {}-D actions, training batch {}",
        dir.display(),
        w.params as f64 / 1e6,
        cameras.join(", "),
        cfg.obs_horizon,
        cfg.pred_horizon,
        cfg.action_dim,
        w.batch
    )
}

fn bench(dir: &std::path::Path, args: &PolicyBenchArgs) -> anyhow::Result<()> {
    let mut w = Workload::load(dir, args.batch_size)?;
    println!("\n{}", describe(dir, &w));
    let mut rng = StdRng::seed_from_u64(0);
    // Per mode (composed, fused), per round: the three medians.
    let mut rounds: [Vec<[f64; MEASUREMENTS]>; 2] = [Vec::new(), Vec::new()];
    for round in 0..args.rounds.max(1) {
        let order = if round % 2 == 0 { [0, 1] } else { [1, 0] };
        for i in order {
            let mode = Mode::BOTH[i];
            rounds[i].push(with_mode(mode, || w.measure(args.runs, &mut rng))?);
        }
    }
    println!("{:<34} {:>12} {:>12} {:>8}   every round's ratio", "", "composed", "fused", "ratio");
    let names = [
        format!("chunk inference DDIM {}", w.cfg.num_inference_steps),
        format!("chunk inference DDPM {}", w.cfg.num_train_timesteps),
        format!("train step, batch {}", w.batch),
    ];
    for (m, name) in names.iter().enumerate() {
        let of = |mode: usize| rounds[mode].iter().map(|r| r[m]).collect::<Vec<_>>();
        let ratios: Vec<f64> = of(0).iter().zip(of(1)).map(|(c, f)| c / f).collect();
        let each: Vec<String> = ratios.iter().map(|r| format!("{r:.2}x")).collect();
        println!(
            "{name:<34} {:>9.1} ms {:>9.1} ms {:>7.2}x   {}",
            median(&of(0)),
            median(&of(1)),
            median(&ratios),
            each.join(" ")
        );
    }
    let sps = |mode: usize| w.batch as f64 / (median(&rounds[mode].iter().map(|r| r[2]).collect::<Vec<_>>()) / 1e3);
    println!("{:<34} {:>9.1}    {:>9.1}    {:>7.2}x", "training samples/s", sps(0), sps(1), sps(1) / sps(0));
    Ok(())
}

pub fn run(args: &PolicyBenchArgs) -> anyhow::Result<()> {
    println!("machine: {}; the kernels use {} threads", crate::machine::describe(), falcon_kernels::threads());
    println!(
        "medians of {} rounds x {} runs (after a warm-up each); composed and fused rounds alternate, the ratio is the median of the rounds' ratios",
        args.rounds.max(1),
        args.runs.max(1)
    );
    for dir in &args.checkpoints {
        bench(dir, args)?;
    }
    println!("GPU: this build is CPU-only (candle's `cuda` feature is not enabled).");
    Ok(())
}
