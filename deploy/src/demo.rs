//! `falcon demo`: the router, the simulator, the coordinator, the arm agent and the base agent as five separate
//! processes on Zenoh (127.0.0.1), driven by the shipped checkpoints of each task (`models/<task>/{coordinator,
//! arm,base}`) with `z_t` required, from the chosen region; prints the stage-wise result as the simulator
//! reports it on the `episode` key, the rate of every stream as an outside subscriber sees it, the policies'
//! inference times and late chunks and the simulator's overruns, and writes a PNG of `rho_t` and `p_t` over the
//! first episode beside the true phase ([`crate::demo_watch`]).
//!
//! Every process authenticates as its own role with credentials drawn for this run (in the run's temporary
//! directory, removed afterwards), and the router applies the deployment's access control
//! ([`crate::credentials`]): the demo runs isolated the way a deployment does.

use std::net::{SocketAddr, TcpStream};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{ensure, Context};
use clap::Args;
use falcon_common::clock::Clock;
use falcon_common::config::{FalconConfig, ZenohMode};
use falcon_common::msg::EpisodeControl;
use falcon_common::transport::Node;
use falcon_common::Role;
use falcon_eval::StageTable;
use falcon_sim::episode::EpisodeReport;
use falcon_sim::task::TaskDef;
use zenoh::Wait;

#[derive(Debug, Args)]
pub struct DemoArgs {
    /// Tasks to run, comma-separated.
    #[arg(long, default_value = "t1,t2")]
    pub tasks: String,
    #[arg(long, default_value = "center")]
    pub region: String,
    /// Episodes per task.
    #[arg(long, default_value_t = 2)]
    pub episodes: u64,
    /// First seed (the demonstrations used seeds from 0).
    #[arg(long, default_value_t = 1000)]
    pub seed: u64,
    /// Checkpoints: `<models>/<task>/arm` and `<models>/<task>/base`, and `<models>/<task>/coordinator` for
    /// FALCON (z_t required; what `falcon train` writes). The default is the shipped FALCON checkpoints;
    /// `models/no-zt` is the decoupled pair without a coordinator (see models/README.md).
    #[arg(long, default_value = "models")]
    pub models: PathBuf,
    /// Simulator mode: realtime (wall clock, inference competes with control) or lockstep.
    #[arg(long, default_value = "realtime")]
    pub sim_mode: String,
    /// Router port on 127.0.0.1.
    #[arg(long, default_value_t = 7460)]
    pub port: u16,
    /// Camera side the simulator renders; default: the checkpoints' image side.
    #[arg(long)]
    pub image_size: Option<u32>,
    /// Where the phase plots go (`<task>-phases.png`).
    #[arg(long, default_value = "demo-plots")]
    pub plots: PathBuf,
}

/// How long the router may take to listen, and the agents to load their checkpoints and join.
const ROUTER_START: Duration = Duration::from_secs(15);
const AGENTS_START: Duration = Duration::from_secs(120);
/// How long the results may take to arrive once the simulator has exited (they are on their way by then).
const RESULTS_AFTER_EXIT: Duration = Duration::from_secs(10);

/// The run's temporary directory (configs and credentials), removed however the demo ends.
struct RunDir(PathBuf);

impl Drop for RunDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// Child processes killed (SIGTERM, then SIGKILL) when dropped.
struct Procs(Vec<(String, Child)>);

impl Drop for Procs {
    fn drop(&mut self) {
        for (_, child) in &mut self.0 {
            let _ = Command::new("kill").arg("-TERM").arg(child.id().to_string()).status();
        }
        let deadline = Instant::now() + Duration::from_secs(3);
        for (name, child) in &mut self.0 {
            while Instant::now() < deadline {
                if let Ok(Some(_)) = child.try_wait() {
                    break;
                }
                std::thread::sleep(Duration::from_millis(20));
            }
            if let Ok(None) = child.try_wait() {
                tracing::warn!(%name, "did not stop on SIGTERM; killing");
                let _ = child.kill();
                let _ = child.wait();
            }
        }
    }
}

/// The run's directory with fresh credentials and its configs, for a simulator in `sim_mode`.
fn prepare(base_config: &FalconConfig, sim_mode: &str) -> anyhow::Result<(RunDir, Configs)> {
    let dir = RunDir(std::env::temp_dir().join(format!("falcon-demo-{}", std::process::id())));
    std::fs::create_dir_all(&dir.0)?;
    let credentials = dir.0.join("credentials");
    crate::credentials::write(&credentials, &crate::credentials::Templates::local(), true)?;
    let configs = Configs::write(&dir.0, &credentials, base_config, sim_mode)?;
    Ok((dir, configs))
}

/// The distributed execution path of `falcon eval --distributed`: `episodes` episodes of `task` from `region`
/// (seeds from `seed`) with one task's checkpoints in `models` (`arm`, `base`, and `coordinator` for FALCON)
/// as separate processes over Zenoh in lockstep, isolated as the demo is. The simulator's reports, in order.
pub fn run_lockstep(
    models: &Path,
    task: &TaskDef,
    run: &LockstepRun,
    base_config: &FalconConfig,
) -> anyhow::Result<Vec<EpisodeReport>> {
    let exe = std::env::current_exe().context("cannot find the falcon executable")?;
    let args = DemoArgs {
        tasks: task.id.clone(),
        region: run.region.clone(),
        episodes: run.episodes,
        seed: run.seed,
        models: models.to_path_buf(),
        sim_mode: "lockstep".into(),
        port: run.port,
        image_size: Some(run.image_size),
        plots: PathBuf::new(),
    };
    let (_dir, configs) = prepare(base_config, &args.sim_mode)?;
    let endpoint = format!("tcp/127.0.0.1:{}", run.port);
    let table = run_task(&args, &exe, &endpoint, &configs, task, models, base_config, false)?;
    Ok(table.reports)
}

/// Which episodes a lockstep run plays: `episodes` from `region` with seeds from `seed`, at `image_size`,
/// its router on 127.0.0.1:`port`.
#[derive(Debug, Clone)]
pub struct LockstepRun {
    pub region: String,
    pub seed: u64,
    pub episodes: u64,
    pub image_size: u32,
    pub port: u16,
}

pub fn run(args: &DemoArgs, base_config: &FalconConfig) -> anyhow::Result<()> {
    let exe = std::env::current_exe().context("cannot find the falcon executable")?;
    let endpoint = format!("tcp/127.0.0.1:{}", args.port);
    let (_dir, configs) = prepare(base_config, &args.sim_mode)?;
    for task_id in args.tasks.split(',').map(str::trim).filter(|t| !t.is_empty()) {
        let task = TaskDef::load(task_id)?;
        let models = args.models.join(&task.id);
        let system = System::of(&models);
        if system != System::Centralized {
            for side in ["arm", "base"] {
                ensure!(
                    models.join(side).join(falcon_policy::checkpoint::META_FILE).is_file(),
                    "no {side} checkpoint for {} in {} (train them with `falcon train --task {}`)",
                    task.id,
                    models.join(side).display(),
                    task.id
                );
            }
        }
        println!(
            "== {}: {} ({} episodes from {}; {})",
            task.id,
            task.instruction,
            args.episodes,
            args.region,
            match system {
                System::Falcon => "coordinator and z_t",
                System::Decoupled => "no coordinator checkpoint: the agents without z_t",
                System::Centralized => "a centralized checkpoint: one program drives both sides",
            }
        );
        let table = run_task(args, &exe, &endpoint, &configs, &task, &models, base_config, true)?;
        print!("{table}");
    }
    Ok(())
}

/// Which programs a task's checkpoint directory runs, by what it holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum System {
    /// `coordinator/` beside `arm/` and `base/`: FALCON, z_t required.
    Falcon,
    /// `arm/` and `base/` alone: the decoupled pair without z_t.
    Decoupled,
    /// A CDP or ACT checkpoint: `falcon agent-centralized` drives both sides.
    Centralized,
}

impl System {
    fn of(models: &Path) -> System {
        if falcon_agent::centralized_cli::JointKind::of(models).is_some() {
            System::Centralized
        } else if models.join("coordinator").join(falcon_coordinator::model::checkpoint::META_FILE).is_file() {
            System::Falcon
        } else {
            System::Decoupled
        }
    }
}

/// The run's FALCON configs: the router's, and the one every program shares (each reads its own role's
/// Zenoh credentials through `{role}`).
struct Configs {
    router: PathBuf,
    /// For a task with a coordinator checkpoint: the agents act only on a fresh `z_t`.
    programs: PathBuf,
    /// For a task without one (the decoupled no-z_t pair): no program waits for `z_t`.
    programs_without_latent: PathBuf,
    /// The programs' `zenoh.config_file`, for the demo's own node.
    zenoh_file: PathBuf,
}

impl Configs {
    fn write(dir: &Path, credentials: &Path, base: &FalconConfig, sim_mode: &str) -> anyhow::Result<Configs> {
        let zenoh_file = credentials.join(format!("{}.json5", falcon_common::transport::ROLE_PLACEHOLDER));
        let router_file = credentials.join(crate::credentials::ROUTER_FILE);
        // The agents act only on a fresh z_t, as deployed. In lockstep they run on the simulator's clock, their
        // chunks landing as `clock.sim_inference` says.
        let clock = match sim_mode {
            "lockstep" => {
                format!("\n[clock]\nsource = \"sim\"\nsim_inference = \"{}\"\n", base.clock.sim_inference.name())
            }
            _ => String::new(),
        };
        let toml_path = |p: &Path| toml_string(&p.to_string_lossy());
        let write = |name: &str, require_latent: bool| -> anyhow::Result<PathBuf> {
            let path = dir.join(name);
            std::fs::write(
                &path,
                format!(
                    "robot = {}\n\n[zenoh]\nconfig_file = {}\n\n[safety]\nrequire_latent = {require_latent}\n{clock}",
                    toml_string(&base.robot),
                    toml_path(&zenoh_file)
                ),
            )?;
            Ok(path)
        };
        let programs = write("falcon.toml", true)?;
        let programs_without_latent = write("falcon-no-z_t.toml", false)?;
        let router = dir.join("router.toml");
        std::fs::write(
            &router,
            format!("robot = {}\n\n[zenoh]\nconfig_file = {}\n", toml_string(&base.robot), toml_path(&router_file)),
        )?;
        Ok(Configs { router, programs, programs_without_latent, zenoh_file })
    }
}

/// A TOML basic string (the temporary directory may hold any character).
fn toml_string(s: &str) -> String {
    serde_json::to_string(s).expect("a string serialises")
}

/// Prints the streams' rates over the episodes (from the first start to the last result), the programs'
/// timing, and writes the first episode's phase plot.
fn report_measurements(
    args: &DemoArgs,
    task: &TaskDef,
    watch: &crate::demo_watch::Watch,
    events: &[(Instant, EpisodeControl)],
    reports: &[falcon_common::transport::Introspection],
    with_coordinator: bool,
) -> anyhow::Result<()> {
    let starts: Vec<Instant> =
        events.iter().filter(|(_, m)| matches!(m, EpisodeControl::Start { .. })).map(|(t, _)| *t).collect();
    let ends: Vec<Instant> =
        events.iter().filter(|(_, m)| matches!(m, EpisodeControl::Result { .. })).map(|(t, _)| *t).collect();
    let (Some(&first), Some(&last)) = (starts.first(), ends.last()) else {
        println!("  (no episode ran: no rates measured)");
        return Ok(());
    };
    let rates = watch.rates(first, last);
    // Without a coordinator there is no z_t stream to count.
    let rates: Vec<_> = rates.into_iter().filter(|(name, _, _)| with_coordinator || *name != "latent").collect();
    crate::demo_watch::print_rates(&rates);
    crate::demo_watch::print_program_status(reports);
    if !with_coordinator {
        return Ok(());
    }
    let first_end = ends.iter().copied().find(|t| *t > first).unwrap_or(last);
    let samples = watch.phases(first, first_end);
    if samples.is_empty() {
        println!("  no z_t received during the first episode: no phase plot");
        return Ok(());
    }
    std::fs::create_dir_all(&args.plots).with_context(|| format!("cannot create {}", args.plots.display()))?;
    let path = args.plots.join(format!("{}-phases.png", task.id));
    let names: Vec<String> = task.phases.iter().map(|p| p.name.clone()).collect();
    let title = format!("{} seed {}: z_t phase belief and progress over Zenoh", task.id, args.seed);
    falcon_eval::phase_plot::phase_png(&path, &title, &names, &samples)?;
    println!("  phase plot: {}", path.display());
    Ok(())
}

/// Waits until the router accepts TCP connections, as long as it runs.
fn wait_for_router(router: &mut Child, addr: SocketAddr) -> anyhow::Result<()> {
    let deadline = Instant::now() + ROUTER_START;
    loop {
        if let Some(status) = router.try_wait()? {
            anyhow::bail!("the router exited before listening on {addr} ({status}); is the port taken? (--port)");
        }
        if TcpStream::connect_timeout(&addr, Duration::from_millis(200)).is_ok() {
            return Ok(());
        }
        ensure!(Instant::now() < deadline, "the router is not listening on {addr} after {ROUTER_START:?}");
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// Waits until every one of `roles` holds its liveliness token, as long as every child runs.
fn wait_for_agents(node: &Node, procs: &mut Procs, roles: &[Role]) -> anyhow::Result<()> {
    let deadline = Instant::now() + AGENTS_START;
    loop {
        for (name, child) in &mut procs.0 {
            if let Some(status) = child.try_wait()? {
                anyhow::bail!("{name} exited before the simulator started ({status})");
            }
        }
        let replies = node
            .session()
            .liveliness()
            .get(node.keys().alive_any())
            .timeout(Duration::from_millis(500))
            .wait()
            .map_err(|e| anyhow::anyhow!("liveliness query: {e}"))?;
        let mut alive = Vec::new();
        while let Ok(reply) = replies.recv() {
            if let Ok(sample) = reply.result() {
                alive.push(sample.key_expr().as_str().to_string());
            }
        }
        let missing: Vec<&str> =
            roles.iter().filter(|r| !alive.contains(&node.keys().alive(**r))).map(|r| r.name()).collect();
        if missing.is_empty() {
            return Ok(());
        }
        ensure!(Instant::now() < deadline, "{} did not come up within {AGENTS_START:?}", missing.join(" and "));
        std::thread::sleep(Duration::from_millis(100));
    }
}

fn spawn(exe: &Path, name: &str, args: &[String]) -> anyhow::Result<(String, Child)> {
    let child = Command::new(exe)
        .args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::inherit())
        .spawn()
        .with_context(|| format!("cannot start {name}"))?;
    Ok((name.to_string(), child))
}

#[allow(clippy::too_many_arguments)] // one task's run: the demo's arguments and what it prepared
fn run_task(
    args: &DemoArgs,
    exe: &Path,
    endpoint: &str,
    configs: &Configs,
    task: &TaskDef,
    models: &Path,
    base_config: &FalconConfig,
    measure: bool,
) -> anyhow::Result<StageTable> {
    let system = System::of(models);
    let with_coordinator = system == System::Falcon;
    let cfg = if with_coordinator { &configs.programs } else { &configs.programs_without_latent }.display().to_string();
    let client = |program: &str| -> Vec<String> {
        [program, "--config", &cfg, "--mode", "client", "--connect", endpoint, "--log", "warn"]
            .iter()
            .map(|s| s.to_string())
            .collect()
    };
    let mut procs = Procs(Vec::new());
    let router_cfg = configs.router.display().to_string();
    let router: Vec<String> = ["--config", &router_cfg, "--listen", endpoint, "--log", "warn", "router"]
        .iter()
        .map(|s| s.to_string())
        .collect();
    procs.0.push(spawn(exe, "router", &router)?);
    wait_for_router(&mut procs.0[0].1, SocketAddr::from(([127, 0, 0, 1], args.port)))?;

    // The demo listens on `episode` for the simulator's results, as the operator's `tool` identity.
    let mut config = base_config.clone();
    config.zenoh.mode = ZenohMode::Client;
    config.zenoh.connect = vec![endpoint.to_string()];
    config.zenoh.listen.clear();
    config.zenoh.config_file = Some(configs.zenoh_file.clone());
    let node = Arc::new(Node::open(&config, Role::Tool, Clock::Wall)?);
    // Counting every stream takes a session that may subscribe to them all: the recorder's identity.
    let recorder = Node::open(&config, Role::Recorder, Clock::Wall)?;
    let results: Arc<Mutex<Vec<(Instant, EpisodeControl)>>> = Arc::default();
    let sink = results.clone();
    let sub = node.subscribe::<EpisodeControl, _>(node.keys().episode(), move |m| {
        if matches!(m, EpisodeControl::Result { .. } | EpisodeControl::Reset { .. } | EpisodeControl::Start { .. }) {
            sink.lock().unwrap().push((Instant::now(), m));
        }
    })?;
    let mut watch = crate::demo_watch::Watch::start(&recorder, node.clone())?;

    if with_coordinator {
        let mut coordinator = client("coordinator");
        coordinator.extend(["--model".to_string(), models.join("coordinator").display().to_string()]);
        coordinator.extend(["--task".to_string(), task.id.clone()]);
        procs.0.push(spawn(exe, "coordinator", &coordinator)?);
    }
    if system == System::Centralized {
        let mut a = client("agent-centralized");
        a.extend(["--policy".to_string(), models.display().to_string()]);
        procs.0.push(spawn(exe, "agent-centralized", &a)?);
    } else {
        for (side, program) in [("arm", "agent-arm"), ("base", "agent-base")] {
            let mut a = client(program);
            a.extend(["--policy".to_string(), models.join(side).display().to_string()]);
            procs.0.push(spawn(exe, program, &a)?);
        }
    }
    // A program declares its liveliness token once its checkpoint is loaded.
    let roles: &[Role] = if with_coordinator {
        &[Role::Coordinator, Role::AgentArm, Role::AgentBase]
    } else {
        &[Role::AgentArm, Role::AgentBase]
    };
    wait_for_agents(&node, &mut procs, roles)?;
    let image_size = args
        .image_size
        .or_else(|| match system {
            System::Centralized => falcon_agent::centralized_cli::image_side(models).ok(),
            _ => crate::policy_cmds::checkpoint_image_side(&models.join("base").display().to_string()),
        })
        .unwrap_or(96);
    let mut sim = client("sim");
    sim.extend(
        [
            "run",
            "--task",
            &task.id,
            "--region",
            &args.region,
            "--seed",
            &args.seed.to_string(),
            "--episodes",
            &args.episodes.to_string(),
            "--mode",
            &args.sim_mode,
            "--image-size",
            &image_size.to_string(),
        ]
        .iter()
        .map(|s| s.to_string()),
    );
    if args.sim_mode == "lockstep" {
        // Lockstep is for runs that must repeat exactly: the simulator never steps without an agent's answer
        // (a policy thinking on a loaded host takes longer than the default answer timeout), unless the agent
        // is gone for a minute.
        sim.extend(["--answer-timeout-ms".to_string(), "60000".to_string()]);
    }
    let mut sim_child = Command::new(exe).args(&sim).stdin(Stdio::null()).stdout(Stdio::null()).spawn()?;
    let limit = Duration::from_secs_f32(task.time_limit_s * args.episodes as f32 * 4.0 + 60.0);
    let started = Instant::now();
    let status = loop {
        if let Some(status) = sim_child.try_wait()? {
            break status;
        }
        if started.elapsed() > limit {
            let _ = sim_child.kill();
            anyhow::bail!("the simulator did not finish within {limit:?}");
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    ensure!(status.success(), "the simulator exited with {status}");
    // The simulator closed its session after its last result, so that result is at the router or beyond:
    // wait for it here (bounded) rather than guessing how long the last hop takes.
    let results_in =
        |r: &[(Instant, EpisodeControl)]| r.iter().filter(|(_, m)| matches!(m, EpisodeControl::Result { .. })).count();
    let deadline = Instant::now() + RESULTS_AFTER_EXIT;
    while (results_in(&results.lock().unwrap()) as u64) < args.episodes && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(20));
    }
    let reports = watch.finish();
    if measure {
        report_measurements(args, task, &watch, &results.lock().unwrap(), &reports, with_coordinator)?;
    }
    // Our own sessions first, while the router still runs to take their goodbye.
    drop(watch);
    drop(sub);
    drop(recorder);
    drop(node);
    drop(procs);

    let stages = task.stages().iter().map(|s| s.name().to_string()).collect();
    let mut table = StageTable::new(
        format!(
            "{} from {} (simulator, {} over Zenoh)",
            task.id,
            args.region,
            match system {
                System::Falcon => "coordinator and two agents",
                System::Decoupled => "two agents",
                System::Centralized => "one centralized program driving both sides",
            }
        ),
        stages,
    );
    let mut seed = args.seed;
    for (_, m) in results.lock().unwrap().iter() {
        match m {
            EpisodeControl::Reset { seed: s, .. } => seed = *s,
            EpisodeControl::Result { success, reason, stages, duration_s, .. } => table.push(EpisodeReport {
                task: task.id.clone(),
                region: args.region.clone(),
                seed,
                success: *success,
                reason: reason.clone(),
                stages: stages.clone(),
                duration_s: *duration_s,
                ik_failures: 0,
                tcp_at_end: [0.0; 3],
                toy_at_end: [0.0; 3],
            }),
            _ => {}
        }
    }
    ensure!(
        table.episodes() as u64 == args.episodes,
        "received {} of {} episode results",
        table.episodes(),
        args.episodes
    );
    Ok(table)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lockstep_programs_get_the_simulated_clock_and_its_inference_timing() {
        let dir = tempfile::tempdir().unwrap();
        let mut base = FalconConfig::default();
        base.clock.sim_inference = falcon_common::config::SimInference::NextTick;
        let read = |path: &Path| -> FalconConfig { toml::from_str(&std::fs::read_to_string(path).unwrap()).unwrap() };
        let configs = Configs::write(dir.path(), Path::new("creds"), &base, "lockstep").unwrap();
        for path in [&configs.programs, &configs.programs_without_latent] {
            let clock = read(path).clock;
            assert_eq!(clock.source, falcon_common::config::ClockSource::Sim);
            assert_eq!(clock.sim_inference, falcon_common::config::SimInference::NextTick);
        }
        let configs = Configs::write(dir.path(), Path::new("creds"), &base, "realtime").unwrap();
        assert_eq!(read(&configs.programs).clock.source, falcon_common::config::ClockSource::Wall);
    }
}
