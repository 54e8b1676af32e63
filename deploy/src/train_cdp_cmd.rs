//! `falcon train-cdp`: the paper's centralized diffusion policy baseline (CDP) on the episodes FALCON trains on:
//! one policy over all three cameras and both sides' proprioception that predicts the joint arm + base action,
//! written to `OUT` (`centralized.json`, `model.safetensors`, `loss.csv`, `loss.png`, `train_state/`). The
//! arguments both centralized trainers (`train-cdp`, `train-act`) take live here too.

use std::path::PathBuf;

use clap::Args;
use falcon_policy::dataset::{DatasetConfig, LoadReport};
use falcon_policy::train::{RunSettings, RunSummary, TrainConfig};
use falcon_train::centralized::{train_centralized, CentralizedJob};

/// Data, output and run settings of a centralized baseline's training.
#[derive(Debug, Args)]
pub struct CentralizedTrainArgs {
    /// Episode files or directories of them (`falcon collect`, `falcon record`): both sides on one time base.
    /// LeRobotDataset folders are read too (see --lerobot-map).
    #[arg(long, required = true, num_args = 1..)]
    pub data: Vec<PathBuf>,
    /// How the features of LeRobotDataset folders in --data map onto the arm and base (docs/datasets.md).
    #[arg(long)]
    pub lerobot_map: Option<PathBuf>,
    /// Output directory (the checkpoint, loss.csv, loss.png, train_state/).
    #[arg(long)]
    pub out: PathBuf,
    #[arg(long, default_value_t = 2000)]
    pub steps: usize,
    #[arg(long, default_value_t = TrainConfig::default().batch_size)]
    pub batch_size: usize,
    /// Peak learning rate (warm-up, then cosine decay); default: the method's.
    #[arg(long)]
    pub lr: Option<f64>,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Random-crop side of the wrist and body images in training (centre crop at inference); default: no crop.
    #[arg(long)]
    pub arm_crop: Option<u32>,
    /// Random-crop side of the head images.
    #[arg(long)]
    pub base_crop: Option<u32>,
    #[arg(long)]
    pub resume: bool,
    /// Stop after this many total steps (continue later with --resume).
    #[arg(long)]
    pub stop_after: Option<usize>,
}

impl CentralizedTrainArgs {
    /// The run settings, with `default_lr` unless --lr is given.
    pub fn run_settings(&self, default_lr: f64) -> RunSettings {
        RunSettings {
            out: self.out.clone(),
            train: TrainConfig {
                steps: self.steps,
                batch_size: self.batch_size,
                lr: self.lr.unwrap_or(default_lr),
                seed: self.seed,
                ..TrainConfig::default()
            },
            resume: self.resume,
            stop_after: self.stop_after,
            progress: true,
            command: crate::cli::training_command(std::env::args()),
        }
    }

    /// The arm's and the base's dataset configs (their crops; horizons as the method sets them).
    pub fn datasets(&self) -> anyhow::Result<(DatasetConfig, DatasetConfig)> {
        let mapping = crate::policy_cmds::lerobot_mapping(self.lerobot_map.as_deref())?;
        let dataset = |crop| DatasetConfig { crop, lerobot_mapping: mapping.clone(), ..DatasetConfig::default() };
        Ok((dataset(self.arm_crop), dataset(self.base_crop)))
    }
}

/// Prints what a centralized training run did.
pub fn report(out: &std::path::Path, s: &RunSummary, load: &LoadReport) {
    print!("{load}");
    println!(
        "{} steps in {:.0} s ({:.1} samples/s, {} parameters): loss {:.4}{}",
        s.steps,
        s.train_s,
        s.samples_per_s,
        s.params,
        s.train_loss,
        s.val_loss.map_or(String::new(), |v| format!(" (validation {v:.4})"))
    );
    println!("{} (hash {})", out.display(), &s.hash[..16]);
}

#[derive(Debug, Args)]
pub struct TrainCdpArgs {
    #[command(flatten)]
    pub run: CentralizedTrainArgs,
    /// Model sizes as JSON (a `PolicyConfig`; dims, cameras and horizons are filled from the data), e.g. a
    /// wider U-Net for the 15-dimensional joint action. Default: the shipped CPU configuration.
    #[arg(long)]
    pub model: Option<PathBuf>,
}

pub fn run(args: &TrainCdpArgs) -> anyhow::Result<()> {
    let (arm_dataset, base_dataset) = args.run.datasets()?;
    let job = CentralizedJob {
        data: args.run.data.clone(),
        run: args.run.run_settings(TrainConfig::default().lr),
        arm_dataset,
        base_dataset,
        policy: crate::policy_cmds::model_config(args.model.as_deref())?,
    };
    let (s, load) = train_centralized(&job)?;
    report(&args.run.out, &s, &load);
    Ok(())
}
