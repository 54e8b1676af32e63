//! `falcon train-policy`, `falcon eval-policy` and `falcon bench policy`.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::Context;
use clap::Args;
use falcon_agent::cli::SidePolicy;
use falcon_agent::diffusion::DiffusionPolicy;
use falcon_agent::Side as AgentSide;
use falcon_agent_arm::ArmSide;
use falcon_agent_base::BaseSide;
use falcon_common::config::{FalconConfig, SimBase};
use falcon_eval::operator::OperatedSide;
use falcon_eval::{run_episode, SideBy, StageTable, TakeoverPlan};
use falcon_policy::dataset::lerobot::LeRobotMapping;
use falcon_policy::dataset::{DatasetConfig, Side};
use falcon_policy::model::PolicyConfig;
use falcon_policy::train::{train, TrainConfig, TrainJob};
use falcon_sim::episode::EpisodeReport;
use falcon_sim::sim::EpisodeSpec;
use falcon_sim::task::TaskDef;

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum SideArg {
    Arm,
    Base,
}

impl From<SideArg> for Side {
    fn from(s: SideArg) -> Side {
        match s {
            SideArg::Arm => Side::Arm,
            SideArg::Base => Side::Base,
        }
    }
}

#[derive(Debug, Args)]
pub struct TrainPolicyArgs {
    #[arg(long, value_enum)]
    pub side: SideArg,
    /// Episode files or directories of them (`falcon collect`, `falcon record`), or LeRobotDataset folders
    /// (v3.0, images in the frames; see --lerobot-map).
    #[arg(long, required = true, num_args = 1..)]
    pub data: Vec<PathBuf>,
    /// How the features of LeRobotDataset folders in --data map onto the sides (a TOML file, docs/datasets.md);
    /// default: the layout `falcon export lerobot` writes.
    #[arg(long)]
    pub lerobot_map: Option<PathBuf>,
    /// Checkpoint directory (created; with --resume, continued).
    #[arg(long)]
    pub out: PathBuf,
    /// Model sizes as JSON (a `PolicyConfig`; side-specific fields are filled from the data). Default: the
    /// shipped CPU configuration.
    #[arg(long)]
    pub model: Option<PathBuf>,
    #[arg(long, default_value_t = TrainConfig::default().steps)]
    pub steps: usize,
    #[arg(long, default_value_t = TrainConfig::default().batch_size)]
    pub batch_size: usize,
    #[arg(long, default_value_t = TrainConfig::default().lr)]
    pub lr: f64,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Continue the run in --out from its training state.
    #[arg(long)]
    pub resume: bool,
    /// Stop after this many total steps (continue later with --resume).
    #[arg(long)]
    pub stop_after: Option<usize>,
    /// Random-crop side in training (centre crop at inference); default: the whole image, no crop.
    #[arg(long)]
    pub crop: Option<u32>,
    /// Condition on `z_t` where the episodes recorded it.
    #[arg(long)]
    pub use_latent: bool,
    /// Composed candle ops instead of the fused CPU kernels (for comparisons).
    #[arg(long)]
    pub no_fused: bool,
}

/// The `--lerobot-map` file, parsed (None: the exported layout).
pub fn lerobot_mapping(path: Option<&std::path::Path>) -> anyhow::Result<Option<LeRobotMapping>> {
    path.map(LeRobotMapping::load).transpose()
}

/// The model sizes in the JSON file at `path` (a `PolicyConfig`), or the shipped CPU configuration.
pub fn model_config(path: Option<&std::path::Path>) -> anyhow::Result<PolicyConfig> {
    Ok(match path {
        Some(path) => PolicyConfig::from_json(
            &std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?,
        )
        .with_context(|| format!("{} refused", path.display()))?,
        None => falcon_policy::model::shipped_config(),
    })
}

pub fn train_policy(args: &TrainPolicyArgs) -> anyhow::Result<()> {
    let _kernels = falcon_kernels::Mode::from_fused(!args.no_fused).enter(); // this thread trains
    let model = model_config(args.model.as_deref())?;
    let job = TrainJob {
        side: args.side.into(),
        data: args.data.clone(),
        out: args.out.clone(),
        train: TrainConfig {
            steps: args.steps,
            batch_size: args.batch_size,
            lr: args.lr,
            seed: args.seed,
            ..TrainConfig::default()
        },
        dataset: DatasetConfig {
            use_latent: args.use_latent,
            crop: args.crop,
            lerobot_mapping: lerobot_mapping(args.lerobot_map.as_deref())?,
            ..DatasetConfig::default()
        },
        model,
        resume: args.resume,
        stop_after: args.stop_after,
        progress: true,
        command: crate::cli::training_command(std::env::args()),
    };
    let s = train(&job)?;
    print!("{}", s.load);
    println!(
        "{} policy: {} parameters, {} steps, train loss {:.4}, val loss {}, {:.0} s ({:.1} samples/s)",
        job.side.name(),
        s.params,
        s.steps,
        s.train_loss,
        s.val_loss.map_or("-".into(), |v| format!("{v:.4}")),
        s.train_s,
        s.samples_per_s
    );
    println!("checkpoint {} (hash {})", args.out.display(), &s.hash[..16]);
    Ok(())
}

#[derive(Debug, Args)]
pub struct EvalPolicyArgs {
    /// t1, t2 or a task file.
    #[arg(long, default_value = "t2")]
    pub task: String,
    #[arg(long, default_value = "center")]
    pub region: String,
    #[arg(long, default_value_t = 20)]
    pub episodes: u64,
    /// First seed (episode i uses seed + i). Expert demonstrations use seeds from 0: evaluate on others.
    #[arg(long, default_value_t = 1000)]
    pub seed: u64,
    /// Base policy checkpoint, `expert`, or `operator:PROFILE`: a simulated operator (skilled, novice,
    /// distracted, shaky, hesitant) drives the base through its teleop interface, as under `--control teleop`.
    #[arg(long)]
    pub base: String,
    /// Arm policy checkpoint, `expert`, or `operator:PROFILE` (as for --base).
    #[arg(long)]
    pub arm: String,
    /// A simulated operator takes a policy-driven side over and hands it back, through the side's take-over
    /// path (as a person at `falcon teleop` does): `SIDE:PROFILE` for the whole episode or
    /// `SIDE:PROFILE@START-END[,START-END]` in seconds of the episode, e.g. `base:novice@3-8`. Repeatable.
    #[arg(long = "take-over")]
    pub take_over: Vec<String>,
    /// Camera side; default: the checkpoints' image side.
    #[arg(long)]
    pub image_size: Option<u32>,
    /// Coordinator checkpoint (`falcon train`): its z_t drives both sides, as in the deployed system.
    /// Without it the sides run without z_t (the decoupled no-z_t pair).
    #[arg(long)]
    pub coordinator: Option<PathBuf>,
    /// Also print the table as one README row per stage-wise result (`| task | base | arm | ... |`).
    #[arg(long)]
    pub markdown: bool,
    /// With --coordinator: write a PNG of rho_t and p_t over the first episode, beside the true phase.
    #[arg(long)]
    pub phase_plot: Option<PathBuf>,
    /// Write every episode's trajectory (trunk, tool centre point, gripper, drawer at 10 Hz) to this CSV, with
    /// each episode's seed and how it ended.
    #[arg(long)]
    pub trace: Option<PathBuf>,
    /// Episodes run in parallel (default: one per core); the table does not depend on it.
    #[arg(long)]
    pub jobs: Option<usize>,
    /// How the simulated base follows `a_quad` (overrides `sim.base`): `tracking` or `legged` (the legged
    /// simulation driven by the learned controller `llc.policy`).
    #[arg(long, value_parser = falcon_sim::cli::parse_sim_base)]
    pub sim_base: Option<SimBase>,
    /// The controller checkpoint the legged base runs (overrides `llc.policy`).
    #[arg(long)]
    pub llc_policy: Option<PathBuf>,
}

pub fn eval_policy(args: &EvalPolicyArgs, config: &FalconConfig) -> anyhow::Result<()> {
    let mut config = config.clone();
    falcon_sim::cli::apply_sim_base(&mut config, args.sim_base, args.llc_policy.clone())?;
    let config = &config;
    let table = evaluate(args, config)?;
    print!("{table}");
    if args.markdown {
        let label = |who: &str| match who.strip_prefix("operator:") {
            Some(profile) => format!("operator ({profile})"),
            None if who == "expert" => "expert".to_string(),
            None => "policy".to_string(),
        };
        let z = if args.coordinator.is_some() { "z_t" } else { "no z_t" };
        println!("{}", table.markdown_header());
        println!("{}", table.markdown_row(&args.task.to_uppercase(), &label(&args.base), &label(&args.arm), z));
    }
    Ok(())
}

/// Runs the episodes and returns the stage-wise table.
pub fn evaluate(args: &EvalPolicyArgs, config: &FalconConfig) -> anyhow::Result<StageTable> {
    let task = TaskDef::load(&args.task)?;
    task.region(&args.region)?;
    // Loaded once here so a bad checkpoint is refused before any episode; each episode loads its own copy (the
    // runtime moves a policy onto its worker thread), so every episode starts from the same sampler state.
    let take_over = TakeOvers::parse(&args.take_over)?;
    side_by::<BaseSide>(&args.base, take_over.base.as_ref())?;
    side_by::<ArmSide>(&args.arm, take_over.arm.as_ref())?;
    let coordinator =
        |task: &falcon_tasks::Task| -> anyhow::Result<Option<Box<dyn falcon_coordinator::LatentEncoder>>> {
            args.coordinator
                .as_ref()
                .map(|dir| falcon_coordinator::cli::load_encoder(Some(dir.clone()), task))
                .transpose()
        };
    coordinator(&task)?;
    let image_size = match args.image_size {
        Some(s) => s,
        None => checkpoint_image_side(&args.base).or_else(|| checkpoint_image_side(&args.arm)).unwrap_or(96),
    };
    let mut title = format!("{} from {} (base: {}, arm: {}", task.id, args.region, args.base, args.arm);
    for plan in &args.take_over {
        title.push_str(&format!(", take-over {plan}"));
    }
    title.push(')');
    let mut table = StageTable::new(title, task.stages().iter().map(|s| s.name().to_string()).collect());
    let bar = falcon_sim::collect::progress_bar(args.episodes, &format!("eval {} {}", task.id, args.region));
    let started = Instant::now();
    // Episodes are independent (each builds its own simulator, policies and coordinator from its seed), so
    // workers take seeds in turn and the table is assembled in seed order: any `--jobs` gives the same table.
    let jobs = falcon_eval::parallel::workers(args.jobs, args.episodes as usize);
    let successes = std::sync::atomic::AtomicU64::new(0);
    let traces: std::sync::Mutex<Vec<Vec<String>>> = std::sync::Mutex::new(vec![Vec::new(); args.episodes as usize]);
    // Handovers, and the driver ticks with an operator holding each side, over all episodes.
    let operated = std::sync::Mutex::new((0u64, falcon_eval::OperatedTicks::default()));
    let episode = |i: u64| -> anyhow::Result<EpisodeReport> {
        let spec = EpisodeSpec { task: task.clone(), region: args.region.clone(), seed: args.seed + i };
        let (base, arm) = (side_by(&args.base, take_over.base.as_ref())?, side_by(&args.arm, take_over.arm.as_ref())?);
        let run = run_episode(&spec, config, image_size, base, arm, coordinator(&task)?)?;
        for h in &run.handovers {
            tracing::info!(
                seed = spec.seed,
                time_s = h.time_s,
                side = h.side,
                to = h.to.name(),
                reason = h.reason,
                "handover"
            );
        }
        {
            let mut totals = operated.lock().expect("operated lock");
            totals.0 += run.handovers.len() as u64;
            totals.1.add(run.operated_ticks);
        }
        if i == 0 {
            if let Some(path) = &args.phase_plot {
                let names: Vec<String> = task.phases.iter().map(|p| p.name.clone()).collect();
                let title = format!("{} seed {}: coordinator phase belief and progress", task.id, spec.seed);
                falcon_eval::phase_plot::phase_png(path, &title, &names, &run.phases)?;
                tracing::info!(path = %path.display(), "phase plot written");
            }
        }
        tracing::debug!(seed = spec.seed, success = run.report.success, reason = %run.report.reason,
            commands = %run.commands, "episode");
        if args.trace.is_some() {
            let ended = run.report.reason.replace(',', ";");
            let rows = run.trajectory.iter().map(|s| format!("{},{},{ended}", spec.seed, s.csv_row())).collect();
            traces.lock().expect("traces lock")[i as usize] = rows;
        }
        Ok(run.report)
    };
    let reports = falcon_eval::parallel::run_indexed(
        args.episodes as usize,
        jobs,
        |i| episode(i as u64).with_context(|| format!("episode seed {}", args.seed + i as u64)),
        |report: &EpisodeReport| {
            let ok = successes.fetch_add(u64::from(report.success), std::sync::atomic::Ordering::Relaxed)
                + u64::from(report.success);
            bar.set_message(format!("{ok} ok"));
            bar.inc(1);
        },
    )?;
    for report in reports {
        table.push(report);
    }
    bar.finish_and_clear();
    if let Some(path) = &args.trace {
        let mut csv = format!("seed,{},ended\n", falcon_eval::TrajectorySample::CSV_HEADER);
        for row in traces.into_inner().expect("traces lock").into_iter().flatten() {
            csv.push_str(&row);
            csv.push('\n');
        }
        std::fs::write(path, csv).with_context(|| format!("writing the trajectory trace {}", path.display()))?;
        tracing::info!(path = %path.display(), "trajectories written");
    }
    let (handovers, ticks) = operated.into_inner().expect("operated lock");
    if handovers > 0 || ticks != falcon_eval::OperatedTicks::default() {
        let seconds = |ticks: u64, hz: f64| ticks as f64 / hz;
        table.note(format!(
            "operators: {handovers} handovers; the base operated for {:.1} s, the arm for {:.1} s in all",
            seconds(ticks.base, BaseSide::driver_hz(config)),
            seconds(ticks.arm, ArmSide::driver_hz(config)),
        ));
    }
    tracing::info!(wall_s = started.elapsed().as_secs_f64(), "evaluation done");
    Ok(table)
}

/// The `--take-over` plans, at most one per side.
#[derive(Default)]
struct TakeOvers {
    base: Option<TakeoverPlan>,
    arm: Option<TakeoverPlan>,
}

impl TakeOvers {
    fn parse(specs: &[String]) -> anyhow::Result<Self> {
        let mut plans = TakeOvers::default();
        for spec in specs {
            let (side, plan) = spec
                .split_once(':')
                .ok_or_else(|| anyhow::anyhow!("--take-over `{spec}` is not SIDE:PROFILE[@START-END,...]"))?;
            let slot = match side {
                "base" => &mut plans.base,
                "arm" => &mut plans.arm,
                _ => anyhow::bail!("--take-over `{spec}`: the side is `base` or `arm`, not `{side}`"),
            };
            anyhow::ensure!(slot.is_none(), "--take-over names the {side} side twice");
            *slot = Some(TakeoverPlan::parse(plan).with_context(|| format!("--take-over `{spec}`"))?);
        }
        Ok(plans)
    }
}

/// `expert`, `operator:PROFILE`, or the side's diffusion policy loaded from the checkpoint at `path`, which
/// the take-over plan's operator takes over if there is one.
fn side_by<S: AgentSide + OperatedSide>(path: &str, take_over: Option<&TakeoverPlan>) -> anyhow::Result<SideBy<S>> {
    let replaced = path == "expert" || path.starts_with("operator:");
    if let (true, Some(_)) = (replaced, take_over) {
        anyhow::bail!("--take-over {}: the side must be driven by a policy to be taken over, not `{path}`", S::NAME);
    }
    if path == "expert" {
        return Ok(SideBy::Expert);
    }
    if let Some(profile) = path.strip_prefix("operator:") {
        return Ok(SideBy::Operator(falcon_sim::experts::OperatorProfile::parse(profile)?));
    }
    let policy: SidePolicy<S> = Box::new(DiffusionPolicy::<S>::load(Path::new(path))?);
    Ok(match take_over {
        Some(plan) => SideBy::TakenOver(policy, plan.clone()),
        None => SideBy::Policy(policy),
    })
}

/// The image side a checkpoint was trained on (`None` for `expert` or an unreadable checkpoint).
pub fn checkpoint_image_side(path: &str) -> Option<u32> {
    if path == "expert" || path.starts_with("operator:") {
        return None;
    }
    let meta = falcon_policy::checkpoint::CheckpointMeta::read(Path::new(path)).ok()?;
    meta.policy.cameras.first().map(|c| c.image_side as u32)
}
