//! `falcon train-llc`, `falcon eval-llc` and `falcon bench llc`: the learned leg controller's training (PPO on
//! the legged simulation), its evaluation through the deployed controller, and its benchmarks.

use std::path::{Path, PathBuf};

use clap::Args;
use falcon_common::config::FalconConfig;
use falcon_legged::Randomization;
use falcon_llc_train::env::EnvConfig;
use falcon_llc_train::ppo::PpoConfig;
use falcon_llc_train::trainer::{RunSettings, TrainLlcOptions};
use serde::Deserialize;

#[derive(Debug, Args)]
pub struct TrainLlcArgs {
    /// Output directory: the controller checkpoint (`llc.json`, `model.safetensors`), `reward.csv`, the PNG
    /// curves and `train_state/` for `--resume`.
    #[arg(long)]
    pub out: PathBuf,
    /// PPO iterations (each a rollout of `--steps-per-env` steps of every environment, then the update).
    #[arg(long, default_value_t = 1000)]
    pub iterations: usize,
    #[arg(long, default_value_t = 128)]
    pub envs: usize,
    #[arg(long, default_value_t = 24)]
    pub steps_per_env: usize,
    /// Hidden layer widths of the actor and the critic.
    #[arg(long, value_delimiter = ',', default_value = "128,128,128")]
    pub hidden: Vec<usize>,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Threads stepping the environments (default: every core).
    #[arg(long)]
    pub threads: Option<usize>,
    /// TOML with `[env]` (episode, commands, randomization, rewards) and `[ppo]` sections; defaults otherwise.
    #[arg(long)]
    pub settings: Option<PathBuf>,
    /// Continue the run in `--out` from its last checkpoint (the same settings; Adam's moments restart).
    #[arg(long)]
    pub resume: bool,
    /// Checkpoint every this many iterations (and at the end).
    #[arg(long, default_value_t = 25)]
    pub checkpoint_every: usize,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields, default)]
struct SettingsFile {
    env: EnvConfig,
    ppo: PpoConfig,
}

fn read_settings(path: Option<&Path>) -> anyhow::Result<SettingsFile> {
    let Some(path) = path else { return Ok(SettingsFile::default()) };
    let text = std::fs::read_to_string(path).map_err(|e| anyhow::anyhow!("reading {}: {e}", path.display()))?;
    toml::from_str(&text).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))
}

fn cores() -> usize {
    std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1)
}

pub fn train_llc(args: &TrainLlcArgs, config: &FalconConfig) -> anyhow::Result<()> {
    let file = read_settings(args.settings.as_deref())?;
    let options = TrainLlcOptions {
        out: args.out.clone(),
        iterations: args.iterations,
        threads: args.threads.unwrap_or_else(cores),
        settings: RunSettings {
            envs: args.envs,
            steps_per_env: args.steps_per_env,
            hidden: args.hidden.clone(),
            seed: args.seed,
            env: file.env,
            ppo: file.ppo,
        },
        resume: args.resume,
        progress: true,
        checkpoint_every: args.checkpoint_every,
        command: crate::cli::training_command(std::env::args()),
    };
    let report = falcon_llc_train::train(config, &options)?;
    println!(
        "train-llc: {} iterations, {} environment steps in {:.1} min ({:.0} steps/s this run) -> {}",
        report.iterations,
        report.env_steps,
        report.train_s / 60.0,
        report.env_steps_per_s,
        args.out.display()
    );
    if let Some(last) = report.last {
        println!(
            "last iteration: episode return {:.2}, {:.1} s per episode, {:.2} falls per episode, velocity error \
             {:.3} m/s, yaw rate error {:.3} rad/s",
            last.episode_return, last.episode_s, last.fall_rate, last.lin_vel_err, last.yaw_rate_err
        );
    }
    Ok(())
}

#[derive(Debug, Args)]
pub struct EvalLlcArgs {
    /// Controller checkpoint directory.
    #[arg(long)]
    pub policy: PathBuf,
    #[arg(long, default_value_t = 10)]
    pub episodes: usize,
    /// Seconds each command of the schedule is held.
    #[arg(long, default_value_t = 4.0)]
    pub segment_s: f32,
    /// Randomise friction, payload, motor strength and latency as in training (default: the nominal robot).
    #[arg(long)]
    pub randomize: bool,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

pub fn eval_llc(args: &EvalLlcArgs, config: &FalconConfig) -> anyhow::Result<()> {
    let randomization = if args.randomize { Randomization::default() } else { Randomization::none() };
    let report = falcon_llc_train::evaluate::evaluate(
        config,
        &args.policy,
        args.episodes,
        args.segment_s,
        &randomization,
        args.seed,
    )?;
    println!("{report}");
    Ok(())
}

#[derive(Debug, Args)]
pub struct LlcBenchArgs {
    /// Environments for the PPO throughput measurement.
    #[arg(long, default_value_t = 64)]
    pub envs: usize,
    /// Seconds per timed part.
    #[arg(long, default_value_t = 6.0)]
    pub seconds: f64,
    /// Threads for the parallel environments and the load (default: every core).
    #[arg(long)]
    pub threads: Option<usize>,
}

pub fn bench_llc(args: &LlcBenchArgs, config: &FalconConfig) -> anyhow::Result<()> {
    let threads = args.threads.unwrap_or_else(cores);
    let report = falcon_llc_train::bench::run(config, args.envs, threads, args.seconds, crate::machine::describe())?;
    println!("{report}");
    Ok(())
}
