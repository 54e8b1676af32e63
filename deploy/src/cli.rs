//! `falcon` command line.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::atomic::Ordering::Relaxed;

use clap::{Parser, Subcommand};
use falcon_common::cli::{config_or_print, exit_status, init_logging, CommonArgs, Runtime, Shutdown};
use falcon_common::config::FalconConfig;
use falcon_common::Role;

#[derive(Debug, Parser)]
#[command(
    name = "falcon",
    version,
    about = "FALCON operator and deployment tools",
    after_help = "Also runs each program: `falcon sim|agent-arm|agent-base|coordinator ARGS` (see `falcon sim --help`), \
                  `falcon agent-centralized --policy DIR` for a centralized baseline (CDP, ACT) driving both sides, \
                  and `falcon teleop --side arm|base` to take a side over from its running policy."
)]
pub struct Args {
    #[command(flatten)]
    pub common: CommonArgs,
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Run a Zenoh router (default listen tcp/0.0.0.0:7447) for multi-host deployments.
    Router,
    /// Show every running program: what it reads and writes, drops, safety state.
    Status,
    /// Run the learned low-level locomotion controller on its own (for legs driven from another computer than
    /// the base agent): reads `a_quad` and the base state, publishes leg joint commands at `llc.joint_hz`.
    Llc {
        /// Controller checkpoint directory (`llc.json` + `model.safetensors`); default: `llc.policy` in the
        /// config.
        #[arg(long)]
        policy: Option<PathBuf>,
    },
    /// Engage the emergency stop on every driver (or --release it).
    Estop {
        #[arg(long)]
        release: bool,
        #[arg(long, default_value = "operator")]
        reason: String,
    },
    /// Record every stream of the robot, one MCAP file per episode (Reset .. Result), until SIGINT/SIGTERM.
    Record {
        /// Directory for the episode files (created if missing).
        #[arg(long)]
        out: PathBuf,
    },
    /// Serve the running system's cameras, z_t, states and commands to Foxglove over its WebSocket protocol
    /// (ROS 2 schemas, as recordings) until SIGINT/SIGTERM: in Foxglove, open a connection to ws://HOST:PORT.
    View {
        /// Address to listen on (0.0.0.0 to reach it from another host).
        #[arg(long, default_value = "127.0.0.1")]
        host: String,
        #[arg(long, default_value_t = 8765)]
        port: u16,
    },
    /// Run the simulator's scripted experts in-process and record each episode as MCAP (the cameras rendered
    /// at their rates, every stream in its wire encoding), then print the experts' stage-wise success.
    Collect {
        /// Task: t1, t2 or a task file.
        #[arg(long)]
        task: String,
        #[arg(long, default_value_t = 50)]
        episodes: u64,
        /// Directory for the episode files (created if missing).
        #[arg(long)]
        out: PathBuf,
        #[arg(long, default_value = "center")]
        region: String,
        /// First seed; episode i uses seed + i.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Square side of every camera image, pixels.
        #[arg(long, default_value_t = 96)]
        image_size: u32,
        /// Execute the base expert's commands with correlated noise while recording its clean commands as the
        /// labels (DART): demonstrations that include recoveries from off-nominal poses.
        #[arg(long)]
        perturb_base: bool,
        /// Execute the arm expert's end-effector targets with correlated position noise (a few millimetres)
        /// while recording its clean targets as the labels (DART for the arm): demonstrations that steer back
        /// onto the handle and the toy from the small misses a policy makes.
        #[arg(long)]
        perturb_arm: bool,
        /// The base expert parks at a pose drawn per episode around its parking pose: lateral offset within
        /// +-SPREAD m, forward +-SPREAD/2 m, yaw +-SPREAD rad (at most 0.1, inside the Navigation box), so the
        /// arm's demonstrations reach from the spread of stops a base policy makes. 0: always the same pose.
        #[arg(long, default_value_t = 0.0)]
        park_spread: f32,
        /// The arm expert pauses before each manipulation stage for a time drawn per episode and stage in
        /// [0, S) seconds, so the base's demonstrations wait for the arm's progress (what its cameras show),
        /// not for a time. 0: no pause.
        #[arg(long, default_value_t = 0.0)]
        arm_hesitation: f32,
        /// The revision of the arm expert's pick and place plans: v1 (2026-12-19: level pick, the toy let go
        /// inside the drawer; what models/t2 trained on), v2 (2026-12-22: pitched pick, let go above the
        /// middle of the drawer's gap; models/t1), v3 (a look at the cabinet top before the pick, let go at
        /// one spot), v4 (v2 with a slow approach from the ready pose to the pre-grasp; measured, not shipped).
        /// A checkpoint's demonstrations are reproduced with the revision they were recorded by.
        #[arg(long, default_value = "v3")]
        arm_plan: falcon_sim::experts::arm::ArmPlan,
    },
    /// Write recorded demonstrations in another format (a LeRobotDataset).
    #[command(subcommand)]
    Export(crate::export_cmd::ExportFormat),
    /// Train one side's diffusion policy on recorded episodes (progress bar, loss CSV and PNG, resumable).
    TrainPolicy(crate::policy_cmds::TrainPolicyArgs),
    /// Joint training of both policies and the coordinator (L_diff_arm + L_diff_quad + delta L_coord):
    /// writes the coordinator, arm and base checkpoints of one task.
    Train(crate::train_cmd::TrainArgs),
    /// Train the centralized diffusion policy baseline (the paper's CDP): one policy over all three cameras and
    /// both sides' states that predicts the joint arm + base action (progress bar, loss CSV and PNG, resumable).
    TrainCdp(crate::train_cdp_cmd::TrainCdpArgs),
    /// Train the ACT baseline (action chunking with transformers: a CVAE over the joint arm + base action chunk,
    /// temporal ensembling at run time) on all three cameras and both sides' states.
    TrainAct(crate::train_act_cmd::TrainActArgs),
    /// Train the LatentToM baseline: two decentralized diffusion policies with ego and consensus embeddings,
    /// trained centrally with the sheaf loss (restriction maps, theory-of-mind decoders, directional consensus).
    TrainLatentTom(crate::train_latent_tom_cmd::TrainLatentTomArgs),
    /// Replay recorded episodes through a trained run's coordinator as training saw them and as the running
    /// coordinator computes them, and print how far apart the two z_t are.
    CheckLatents(crate::check_latents::CheckLatentsArgs),
    /// Run policies (or experts) on the simulator in-process and print the stage-wise success table.
    EvalPolicy(crate::policy_cmds::EvalPolicyArgs),
    /// The paper's experiments (Table II, Fig. 5): every method from fixed starts in each region through the
    /// deployed runtime; markdown, CSV, JSON and PNG results; resumes an interrupted run.
    Eval(crate::experiment_cmd::EvalArgs),
    /// The human-in-the-loop experiment (paper Table III): a simulated operator drives one side through its
    /// teleop interface while the other side's policy runs; base and arm success per operator profile.
    EvalHitl(crate::hitl_cmd::EvalHitlArgs),
    /// Re-store trained policy checkpoints' weights as f16 (for shipping) and print how far the actions move.
    StoreF16(crate::store_f16::StoreF16Args),
    /// Set how many actions of each sampled chunk policy checkpoints execute before sampling again (their
    /// `n_action_steps`; training never reads it).
    SetActionSteps(crate::action_steps::SetActionStepsArgs),
    /// Pretrain the embedded CLIP (models/clip) on simulator scenes and their state captions.
    PretrainClip(crate::clip_cmds::PretrainClipArgs),
    /// Zero-shot phase accuracy of a CLIP folder on held-out simulator episodes, per task.
    ClipPhaseAccuracy(crate::clip_cmds::ClipPhaseAccuracyArgs),
    /// The demo: simulator, arm agent and base agent as separate processes over Zenoh with the shipped
    /// checkpoints, Task 1 and Task 2 from the center region, stage-wise results.
    Demo(crate::demo::DemoArgs),
    /// Train the learned leg controller with PPO on the legged simulation (through the deployed controller).
    TrainLlc(crate::llc_cmds::TrainLlcArgs),
    /// Tracking errors and falls of a leg controller checkpoint on the legged simulation, as deployed.
    EvalLlc(crate::llc_cmds::EvalLlcArgs),
    /// Benchmarks.
    #[command(subcommand)]
    Bench(Bench),
    /// Run several roles on this machine as child processes (router first), each log line prefixed with its
    /// role; stops them all on SIGINT/SIGTERM or when one exits. Profiles: docs/deployment.md.
    Up(crate::up::UpArgs),
    /// Issue the deployment's TLS certificates (a CA, one leaf per role, CN = role) and optionally the
    /// secured Zenoh configs (mTLS + router access control); see docs/deployment-security.md.
    Certs(crate::certs::CertsArgs),
    /// Write a profile's per-role Zenoh user/password identities and its router's access control (the `local`
    /// profile: one identity per program on one machine); see docs/deployment-security.md.
    Credentials(crate::credentials::CredentialsArgs),
}

#[derive(Debug, Subcommand)]
pub enum Bench {
    /// z_t latency through the FALCON path against raw Zenoh pub/sub of the same bytes.
    Latency(crate::bench_latency::LatencyArgs),
    /// Diffusion-policy chunk inference (DDIM / DDPM) and training throughput, composed vs fused kernels.
    Policy(crate::bench_policy::PolicyBenchArgs),
    /// Milliseconds per z_t tick: the shipped coordinator and a ViT-B/32 one (and PyTorch CLIP if installed).
    Coordinator(crate::bench_coordinator::CoordinatorBenchArgs),
    /// Fused CPU kernels vs composed candle ops (and PyTorch if installed), per op and for the policy
    /// training step and the CLIP ViT-B/32 forward, with per-op profiles.
    Kernels(crate::bench_kernels::KernelBenchArgs),
    /// The legged simulation's speed, PPO environment steps per second, and the leg controller loop's jitter
    /// at 200 and 50 Hz with every core loaded.
    Llc(crate::llc_cmds::LlcBenchArgs),
}

pub fn main() -> ExitCode {
    let args = Args::parse();
    init_logging(&args.common.log);
    exit_status("falcon", dispatch(args))
}

fn dispatch(args: Args) -> anyhow::Result<()> {
    let Some(config) = config_or_print(&args.common)? else { return Ok(()) };
    match args.command {
        Command::Router => crate::tools::router(config),
        Command::Status => crate::tools::status(config),
        Command::Llc { policy } => llc(config, policy),
        Command::Estop { release, reason } => crate::tools::estop(config, release, &reason),
        Command::Record { out } => record(config, &out),
        Command::View { host, port } => view(config, &host, port),
        Command::Collect {
            task,
            episodes,
            out,
            region,
            seed,
            image_size,
            perturb_base,
            perturb_arm,
            park_spread,
            arm_hesitation,
            arm_plan,
        } => {
            anyhow::ensure!(
                arm_hesitation.is_finite() && (0.0..=10.0).contains(&arm_hesitation),
                "--arm-hesitation {arm_hesitation} s outside 0..=10"
            );
            let task = falcon_sim::task::TaskDef::load(&task)?;
            falcon_sim::experts::base::park_for(seed, park_spread)?;
            let operators = falcon_sim::episode::Operators {
                base_perturbation: perturb_base.then(Default::default),
                arm_perturbation: perturb_arm.then(Default::default),
                park_spread,
                arm_hesitation_s: arm_hesitation,
                arm_plan,
                ..Default::default()
            };
            let summary = falcon_sim::collect::collect_with(
                &task, &region, episodes, seed, &out, image_size, &config, operators,
            )?;
            print!("{summary}");
            Ok(())
        }
        Command::Demo(a) => crate::demo::run(&a, &config),
        Command::Export(f) => crate::export_cmd::run(&f),
        Command::TrainPolicy(a) => crate::policy_cmds::train_policy(&a),
        Command::Train(a) => crate::train_cmd::run(&a),
        Command::TrainCdp(a) => crate::train_cdp_cmd::run(&a),
        Command::TrainAct(a) => crate::train_act_cmd::run(&a),
        Command::TrainLatentTom(a) => crate::train_latent_tom_cmd::run(&a),
        Command::CheckLatents(a) => crate::check_latents::run(&a),
        Command::EvalPolicy(a) => crate::policy_cmds::eval_policy(&a, &config),
        Command::Eval(a) => crate::experiment_cmd::run(&a, &config),
        Command::EvalHitl(a) => crate::hitl_cmd::run(&a, &config),
        Command::StoreF16(a) => crate::store_f16::run(&a),
        Command::SetActionSteps(a) => crate::action_steps::set_action_steps(&a),
        Command::PretrainClip(a) => crate::clip_cmds::pretrain_clip(&a),
        Command::ClipPhaseAccuracy(a) => crate::clip_cmds::clip_phase_accuracy(&a),
        Command::TrainLlc(a) => crate::llc_cmds::train_llc(&a, &config),
        Command::EvalLlc(a) => crate::llc_cmds::eval_llc(&a, &config),
        Command::Bench(Bench::Llc(a)) => crate::llc_cmds::bench_llc(&a, &config),
        Command::Bench(Bench::Latency(a)) => crate::bench_latency::run(&a),
        Command::Bench(Bench::Policy(a)) => crate::bench_policy::run(&a),
        Command::Bench(Bench::Kernels(a)) => crate::bench_kernels::run(&a),
        Command::Bench(Bench::Coordinator(a)) => crate::bench_coordinator::run(&a),
        Command::Up(a) => crate::up::run(&a, &args.common),
        Command::Certs(a) => crate::certs::run(&a),
        Command::Credentials(a) => crate::credentials::run(&a),
    }
}

/// Runs the leg controller until SIGINT/SIGTERM.
fn llc(config: FalconConfig, policy: Option<PathBuf>) -> anyhow::Result<()> {
    let Some(checkpoint) = policy.or_else(|| config.llc.policy.clone()) else {
        anyhow::bail!("no controller checkpoint: give --policy DIR or `llc.policy` in the config");
    };
    // The legs belong to the base side: the controller speaks with the base agent's identity.
    let rt = Runtime::start(config, Role::AgentBase, Shutdown::install()?)?;
    let summary = falcon_llc::legs::run_standalone(rt, &checkpoint)?;
    println!("falcon llc: {summary}");
    Ok(())
}

/// Runs the episode recorder until SIGINT/SIGTERM, then prints what it recorded.
fn record(config: FalconConfig, out: &Path) -> anyhow::Result<()> {
    let rt = Runtime::start(config, Role::Recorder, Shutdown::install()?)?;
    tracing::info!(robot = %rt.config.robot, out = %out.display(), "recording episodes");
    let stats = falcon_record::run_recorder(&rt.node, out, || rt.shutdown.requested())?;
    print!("{stats}");
    Ok(())
}

fn view(config: FalconConfig, host: &str, port: u16) -> anyhow::Result<()> {
    let rt = Runtime::start(config, Role::Tool, Shutdown::install()?)?;
    let view = falcon_record::LiveView::start(&rt.node, host, port)?;
    println!(
        "Foxglove live view of robot {}: open a connection to ws://{host}:{} ({} channels); Ctrl-C to stop",
        rt.config.robot,
        view.port(),
        view.channels()
    );
    while !rt.shutdown.requested() {
        std::thread::sleep(std::time::Duration::from_millis(100));
    }
    let counters = view.counters();
    let (forwarded, dropped) = (counters.forwarded.load(Relaxed), counters.dropped_invalid.load(Relaxed));
    println!("{forwarded} messages forwarded, {dropped} dropped (did not decode)");
    Ok(())
}

/// The command line as a checkpoint records it: the program by its name (`falcon`), not by where this
/// machine keeps the binary, so committed checkpoints carry no path of the machine that trained them.
pub fn recorded_command(args: impl IntoIterator<Item = String>) -> String {
    let mut args: Vec<String> = args.into_iter().collect();
    if let Some(program) = args.first_mut() {
        if let Some(name) = Path::new(program.as_str()).file_name().and_then(|n| n.to_str()) {
            *program = name.to_string();
        }
    }
    args.join(" ")
}

/// The command line that reproduces a checkpoint, for its training record: [`recorded_command`] without
/// `--resume` and `--stop-after N`, which say how a run was split into parts, not what it trains (a run
/// resumed to its end records the command of one uninterrupted run, so the experiments can derive the
/// ablations' commands from it).
pub fn training_command(args: impl IntoIterator<Item = String>) -> String {
    let mut kept = Vec::new();
    let mut args = args.into_iter();
    while let Some(arg) = args.next() {
        match arg.as_str() {
            "--resume" => {}
            "--stop-after" => {
                args.next();
            }
            _ if arg.starts_with("--stop-after=") => {}
            _ => kept.push(arg),
        }
    }
    recorded_command(kept)
}

#[cfg(test)]
mod recorded_command_tests {
    use super::{recorded_command, training_command};

    #[test]
    fn a_training_record_leaves_out_how_the_run_was_split() {
        let argv = ["/b/falcon", "train", "--out", "m", "--resume", "--stop-after", "1200", "--steps", "6000"];
        assert_eq!(training_command(argv.map(String::from)), "falcon train --out m --steps 6000");
        let argv = ["falcon", "train-policy", "--stop-after=3", "--seed", "0"];
        assert_eq!(training_command(argv.map(String::from)), "falcon train-policy --seed 0");
    }

    #[test]
    fn the_program_is_recorded_by_name_and_the_arguments_unchanged() {
        let argv = ["/opt/build/release/falcon", "train", "--out", "models/t2"].map(String::from);
        assert_eq!(recorded_command(argv), "falcon train --out models/t2");
        assert_eq!(recorded_command(["falcon".to_string()]), "falcon");
        assert_eq!(recorded_command(Vec::<String>::new()), "");
    }
}
