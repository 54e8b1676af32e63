//! `falcon export lerobot`: recorded demonstrations as a LeRobotDataset (docs/datasets.md).

use std::collections::BTreeMap;
use std::path::PathBuf;

use clap::{Args, Subcommand};
use falcon_policy::dataset::lerobot::{export, ExportOptions};
use falcon_policy::dataset::DatasetConfig;

#[derive(Debug, Subcommand)]
pub enum ExportFormat {
    /// A LeRobotDataset v3.0 (`meta/info.json`, stats, tasks, episodes, parquet frames with PNG images),
    /// loadable with `lerobot.datasets.LeRobotDataset(repo_id, root=OUT)`.
    Lerobot(ExportLerobotArgs),
}

#[derive(Debug, Args)]
pub struct ExportLerobotArgs {
    /// Episode files or directories of them (`falcon collect`, `falcon record`).
    #[arg(long, required = true, num_args = 1..)]
    pub data: Vec<PathBuf>,
    /// The dataset folder to create (must not exist or be empty).
    #[arg(long)]
    pub out: PathBuf,
    /// Frames per second: the policy rate the recordings are aligned at, as for training.
    #[arg(long, default_value_t = 10)]
    pub fps: u32,
    /// `robot_type` in meta/info.json.
    #[arg(long, default_value = "falcon_quadruped_arm")]
    pub robot_type: String,
}

pub fn run(format: &ExportFormat) -> anyhow::Result<()> {
    let ExportFormat::Lerobot(args) = format;
    let mut instructions = BTreeMap::new();
    for id in ["t1", "t2"] {
        instructions.insert(id.to_string(), falcon_tasks::Task::load(id)?.instruction);
    }
    let options = ExportOptions {
        dataset: DatasetConfig { rate_hz: f64::from(args.fps), ..DatasetConfig::default() },
        robot_type: args.robot_type.clone(),
        instructions,
    };
    let bar = falcon_sim::collect::progress_bar(0, "export lerobot");
    let report = export(&args.data, &args.out, &options, Some(&bar))?;
    bar.finish_and_clear();
    for (path, episodes, frames) in &report.exported {
        println!("  {}: {episodes} episode(s), {frames} frames", path.display());
    }
    for s in &report.skipped {
        println!("  skipped {}: {}", s.path.display(), s.reason);
    }
    let s = &report.summary;
    println!(
        "{}: LeRobotDataset {} with {} episodes, {} frames at {} fps, {} task(s), {} data file(s); {} recording(s) skipped",
        args.out.display(),
        falcon_lerobot::CODEBASE_VERSION,
        s.episodes,
        s.frames,
        args.fps,
        s.tasks,
        s.data_files,
        report.skipped.len()
    );
    Ok(())
}
