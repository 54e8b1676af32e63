//! `falcon train-cdp`: the paper's centralized diffusion policy baseline (CDP) on the episodes FALCON trains on:
//! one policy over all three cameras and both sides' proprioception that predicts the joint arm + base action,
//! written to `OUT` (`centralized.json`, `model.safetensors`, `loss.csv`, `loss.png`, `train_state/`).

use std::path::PathBuf;

use clap::Args;
use falcon_policy::dataset::DatasetConfig;
use falcon_policy::train::{RunSettings, TrainConfig};
use falcon_train::centralized::{train_centralized, CentralizedJob};

#[derive(Debug, Args)]
pub struct TrainCdpArgs {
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
    /// Model sizes as JSON (a `PolicyConfig`; dims, cameras and horizons are filled from the data), e.g. a
    /// wider U-Net for the 15-dimensional joint action. Default: the shipped CPU configuration.
    #[arg(long)]
    pub model: Option<PathBuf>,
    #[arg(long, default_value_t = 2000)]
    pub steps: usize,
    #[arg(long, default_value_t = TrainConfig::default().batch_size)]
    pub batch_size: usize,
    #[arg(long, default_value_t = TrainConfig::default().lr)]
    pub lr: f64,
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

pub fn run(args: &TrainCdpArgs) -> anyhow::Result<()> {
    let mapping = crate::policy_cmds::lerobot_mapping(args.lerobot_map.as_deref())?;
    let dataset = |crop| DatasetConfig { crop, lerobot_mapping: mapping.clone(), ..DatasetConfig::default() };
    let job = CentralizedJob {
        data: args.data.clone(),
        run: RunSettings {
            out: args.out.clone(),
            train: TrainConfig {
                steps: args.steps,
                batch_size: args.batch_size,
                lr: args.lr,
                seed: args.seed,
                ..TrainConfig::default()
            },
            resume: args.resume,
            stop_after: args.stop_after,
            progress: true,
            command: crate::cli::recorded_command(std::env::args()),
        },
        arm_dataset: dataset(args.arm_crop),
        base_dataset: dataset(args.base_crop),
        policy: crate::policy_cmds::model_config(args.model.as_deref())?,
    };
    let (s, load) = train_centralized(&job)?;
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
    println!("{} (hash {})", args.out.display(), &s.hash[..16]);
    Ok(())
}
