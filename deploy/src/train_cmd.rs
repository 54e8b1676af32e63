//! `falcon train`: joint training of the arm policy, the base policy and the coordinator's adapter for one
//! task (`falcon_train::joint`), writing `OUT/coordinator`, `OUT/arm`, `OUT/base`.

use std::path::PathBuf;

use anyhow::Context;
use clap::Args;
use falcon_coordinator::model::CoordinatorConfig;
use falcon_policy::dataset::DatasetConfig;
use falcon_policy::train::TrainConfig;
use falcon_train::{ArmSceneAux, JointJob, SceneStart};

#[derive(Debug, Args)]
pub struct TrainArgs {
    /// t1, t2 or a task file: its instruction and phase prompts condition the coordinator.
    #[arg(long)]
    pub task: String,
    /// Episode files or directories of them (`falcon collect`, `falcon record`): both sides on one time base.
    /// LeRobotDataset folders are read too (see --lerobot-map).
    #[arg(long, required_unless_present = "replot", num_args = 1..)]
    pub data: Vec<PathBuf>,
    /// How the features of LeRobotDataset folders in --data map onto the arm and base (a TOML file,
    /// docs/datasets.md); default: the layout `falcon export lerobot` writes.
    #[arg(long)]
    pub lerobot_map: Option<PathBuf>,
    /// Episode files or directories that train the arm (and the coordinator's adapter and contrastive loss)
    /// but not the base's diffusion loss: e.g. demonstrations parked across the Navigation box
    /// (`falcon collect --park-spread`), which teach the arm to reach from any stop and would teach the base to
    /// stop anywhere.
    #[arg(long, num_args = 1..)]
    pub arm_only_data: Vec<PathBuf>,
    /// Output directory: gets coordinator/, arm/, base/, loss.csv, loss.png, train_state/.
    #[arg(long)]
    pub out: PathBuf,
    /// The frozen CLIP (a Hugging Face style folder; the shipped one is models/clip).
    #[arg(long, default_value = "models/clip")]
    pub clip: PathBuf,
    /// Coordinator sizes and loss constants as JSON (a `CoordinatorConfig`); default: the shipped ones.
    #[arg(long)]
    pub coordinator_config: Option<PathBuf>,
    #[arg(long, default_value_t = 2000)]
    pub steps: usize,
    #[arg(long, default_value_t = TrainConfig::default().batch_size)]
    pub batch_size: usize,
    #[arg(long, default_value_t = TrainConfig::default().lr)]
    pub lr: f64,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Random-crop side of the arm's images in training (centre crop at inference); default: no crop.
    #[arg(long)]
    pub arm_crop: Option<u32>,
    /// Random-crop side of the base's images.
    #[arg(long)]
    pub base_crop: Option<u32>,
    /// The arm's image-encoder channels, comma-separated (the stem, then one stride-2 block each; the shipped
    /// encoder is 16,32,64,128, a 4x4 feature map from a 56 px crop): fewer blocks keep a finer map.
    #[arg(long, value_delimiter = ',')]
    pub arm_vision_channels: Option<Vec<usize>>,
    /// Chance per training sample that the arm's diffusion loss sees a zeroed z_t (never at run time), so that
    /// the arm learns to find the toy with its own cameras rather than steer by h_t alone.
    #[arg(long, default_value_t = 0.0)]
    pub arm_latent_dropout: f32,
    /// With --arm-latent-dropout: zero only h_t and keep the phase belief [rho_t, p_t], which times the reach.
    #[arg(long, requires = "arm_latent_dropout")]
    pub arm_latent_dropout_keeps_phase: bool,
    /// Weight of an auxiliary loss that reads what the episode's start drew (the toy's rest position on the
    /// cabinet top, the drawer's opening: what the task's start ranges vary) out of the arm's camera features,
    /// the start rebuilt from the recorded simulator episode's task, region and seed. Training only: it gives
    /// the arm's image encoders a reason to place things, which with z_t always present they hardly learn.
    #[arg(long)]
    pub arm_scene_aux: Option<f32>,
    /// The ablation without the coordination-aware contrastive loss (delta = 0).
    #[arg(long)]
    pub no_contrastive: bool,
    /// The ablation without the phase/progress head (rho uniform, p = 0, in training and at run time).
    #[arg(long)]
    pub no_phase: bool,
    #[arg(long)]
    pub resume: bool,
    /// Stop after this many total steps (continue later with --resume).
    #[arg(long)]
    pub stop_after: Option<usize>,
    /// Only re-draw OUT/loss.png from OUT/loss.csv.
    #[arg(long)]
    pub replot: bool,
}

pub fn run(args: &TrainArgs) -> anyhow::Result<()> {
    let task = falcon_tasks::Task::load(&args.task)?;
    if args.replot {
        falcon_train::replot(&args.out, &task.id)?;
        println!("{}", args.out.join("loss.png").display());
        return Ok(());
    }
    let mut coordinator = match &args.coordinator_config {
        Some(path) => serde_json::from_str::<CoordinatorConfig>(
            &std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?,
        )
        .with_context(|| format!("{} refused", path.display()))?,
        None => CoordinatorConfig::default(),
    };
    if args.no_contrastive {
        coordinator.contrastive.weight = 0.0;
    }
    if args.no_phase {
        coordinator.phase.enabled = false;
    }
    // The adapter reads CLIP's embedding width from the model it is trained on.
    coordinator.adapter.clip_dim = falcon_clip::ClipModel::load(&args.clip, &candle_core::Device::Cpu)
        .with_context(|| format!("loading CLIP from {}", args.clip.display()))?
        .config()
        .projection_dim;
    let mapping = crate::policy_cmds::lerobot_mapping(args.lerobot_map.as_deref())?;
    let dataset = |crop| DatasetConfig { crop, lerobot_mapping: mapping.clone(), ..DatasetConfig::default() };
    let job = JointJob {
        task,
        data: args.data.clone(),
        arm_only_data: args.arm_only_data.clone(),
        out: args.out.clone(),
        clip: args.clip.clone(),
        train: TrainConfig {
            steps: args.steps,
            batch_size: args.batch_size,
            lr: args.lr,
            seed: args.seed,
            ..TrainConfig::default()
        },
        arm_dataset: dataset(args.arm_crop),
        base_dataset: dataset(args.base_crop),
        policy: falcon_policy::model::shipped_config(),
        arm_vision_channels: args.arm_vision_channels.clone(),
        arm_latent_dropout: args.arm_latent_dropout,
        arm_latent_dropout_keeps_phase: args.arm_latent_dropout_keeps_phase,
        arm_scene_aux: args.arm_scene_aux.map(|weight| ArmSceneAux { weight, scene_start: scene_start_of_episode }),
        coordinator,
        resume: args.resume,
        stop_after: args.stop_after,
        progress: true,
        command: crate::cli::training_command(std::env::args()),
    };
    let s = falcon_train::train(&job)?;
    println!(
        "{} steps on {} joint samples in {:.0} s: L_diff arm {:.4}, L_diff quad {:.4}, L_coord {:.4}, L_tot {:.4}{}",
        s.steps,
        s.samples,
        s.train_s,
        s.last.arm,
        s.last.base,
        s.last.coord,
        s.last.total,
        s.last.val_total.map_or(String::new(), |v| format!(" (validation {v:.4})"))
    );
    println!("zero-shot phase (argmax rho) over the training ticks: {:?}", s.phase_histogram);
    for (name, hash) in [("coordinator", &s.coordinator_hash), ("arm", &s.arm_hash), ("base", &s.base_hash)] {
        println!("{} (hash {})", args.out.join(name).display(), &hash[..16]);
    }
    Ok(())
}

/// What the simulator drew for the start of a recorded episode: the world its task, region and seed rebuild
/// (the draw does not depend on the experts, perturbations or base model that collected it).
pub fn scene_start_of_episode(meta: &falcon_record::EpisodeMeta) -> anyhow::Result<SceneStart> {
    // Only a simulator episode the scripted collector wrote is rebuilt from its seed (a LeRobot import or a
    // recording of a robot has no such start).
    let recorder = meta.extra.get("recorder").map_or("", String::as_str);
    anyhow::ensure!(
        recorder.starts_with("falcon collect"),
        "recorder is `{recorder}`, not `falcon collect`: its start cannot be rebuilt from its seed"
    );
    let task = falcon_sim::task::TaskDef::load(&meta.task_id)
        .with_context(|| format!("task `{}` of the recording", meta.task_id))?;
    let spec = falcon_sim::sim::EpisodeSpec { task, region: meta.region.clone(), seed: meta.seed };
    let world = falcon_sim::sim::SimWorld::new(&spec, Default::default())?;
    let (toy, drawer) = (world.toy.position, world.cabinet.top().opening);
    Ok(SceneStart { toy_xy: [toy.x, toy.y], drawer_opening: drawer })
}
