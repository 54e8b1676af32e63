//! `falcon up`: runs a chosen set of roles on this machine as child processes of the one `falcon` binary (it
//! re-executes itself with each role's subcommand, see [`crate::roles`]), with every child's log lines prefixed
//! by its role. It stops them all on SIGINT/SIGTERM, or as soon as one exits on its own (naming it); then it
//! exits non-zero.
//!
//! Configs come from a deployment profile (`deploy/profiles/<name>/`, see docs/deployment.md): the router gets
//! the profile's `router.toml`, every other role `falcon.toml` (or `--config FILE`). A profile whose configs
//! point into its `credentials/` directory (the `local` profile: one Zenoh identity per role, see
//! [`crate::credentials`]) gets that directory written before anything starts: passwords drawn the first time,
//! kept afterwards, the configs refreshed so the router's access control follows this build. Children run in their own
//! process group, so a Ctrl-C in the terminal reaches `falcon up` alone and each child gets exactly one SIGTERM
//! (a second signal makes a FALCON program exit at once, skipping its hold-before-exit).

use std::io::{BufRead, BufReader, IsTerminal, Read};
use std::net::{SocketAddr, TcpStream};
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use anyhow::{bail, ensure, Context};
use clap::Args;
use falcon_common::cli::{CommonArgs, Shutdown};
use falcon_common::config::FalconConfig;
use falcon_common::Role;

#[derive(Debug, Args)]
pub struct UpArgs {
    /// Roles to run, comma-separated: router, sim, agent-arm, agent-base, coordinator, record.
    #[arg(long, value_delimiter = ',', required = true)]
    pub roles: Vec<String>,
    /// Deployment profile: a name under deploy/profiles/ (from the working directory) or a directory. It holds
    /// router.toml (the router's config) and falcon.toml (every other role's).
    #[arg(long, default_value = "local")]
    pub profile: String,
    /// Config for every role but the router, instead of the profile's falcon.toml.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Extra arguments for one role, `ROLE=ARGS` (split at whitespace), repeatable, e.g.
    /// `--role-args 'sim=run --task t2 --episodes 20'` or `--role-args 'agent-arm=--policy models/t2/arm'`.
    /// Defaults: sim `run`, record `--out recordings`.
    #[arg(long = "role-args", value_name = "ROLE=ARGS")]
    pub role_args: Vec<String>,
    /// Seconds each child gets to stop after SIGTERM before it is killed.
    #[arg(long, default_value_t = 5.0)]
    pub stop_timeout: f64,
}

/// A program `falcon up` can run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum UpRole {
    Router,
    Sim,
    AgentArm,
    AgentBase,
    Coordinator,
    Record,
}

impl UpRole {
    pub const ALL: [UpRole; 6] =
        [UpRole::Router, UpRole::Sim, UpRole::AgentArm, UpRole::AgentBase, UpRole::Coordinator, UpRole::Record];

    pub fn name(self) -> &'static str {
        match self {
            UpRole::Router => "router",
            UpRole::Sim => "sim",
            UpRole::AgentArm => "agent-arm",
            UpRole::AgentBase => "agent-base",
            UpRole::Coordinator => "coordinator",
            UpRole::Record => "record",
        }
    }

    pub fn parse(name: &str) -> anyhow::Result<UpRole> {
        UpRole::ALL.into_iter().find(|r| r.name() == name).with_context(|| {
            let all: Vec<_> = UpRole::ALL.iter().map(|r| r.name()).collect();
            format!("unknown role `{name}` in --roles (known: {})", all.join(", "))
        })
    }

    /// The role its program's node holds, which picks its identity (`{role}` in `zenoh.config_file`).
    /// The router runs its node as `tool`; an agent started with `--control teleop` holds the teleop role.
    pub fn node_role(self) -> Role {
        match self {
            UpRole::Router => Role::Tool,
            UpRole::Sim => Role::Simulator,
            UpRole::AgentArm => Role::AgentArm,
            UpRole::AgentBase => Role::AgentBase,
            UpRole::Coordinator => Role::Coordinator,
            UpRole::Record => Role::Recorder,
        }
    }

    fn default_args(self) -> Vec<String> {
        match self {
            UpRole::Sim => vec!["run".into()],
            UpRole::Record => vec!["--out".into(), "recordings".into()],
            _ => vec![],
        }
    }

    /// `falcon ...` arguments: the programs take their subcommand first (`falcon sim --config ..`); the
    /// router and the recorder are `falcon`'s own subcommands, after its options (`falcon --config .. router`).
    fn argv(self, config: &Path, common: &[String], extra: &[String]) -> Vec<String> {
        let config = ["--config".to_string(), config.display().to_string()];
        let mut argv = Vec::new();
        match self {
            UpRole::Router => {
                argv.extend(config.into_iter().chain(common.iter().cloned()).chain(extra.iter().cloned()));
                argv.push("router".into());
            }
            UpRole::Record => {
                argv.extend(config.into_iter().chain(common.iter().cloned()));
                argv.push("record".into());
                argv.extend(extra.iter().cloned());
            }
            _ => {
                argv.push(self.name().into());
                argv.extend(config.into_iter().chain(common.iter().cloned()).chain(extra.iter().cloned()));
            }
        }
        argv
    }
}

/// One child to start: its role, config file and full argument list.
#[derive(Debug, Clone)]
pub struct Launch {
    pub role: UpRole,
    pub config: PathBuf,
    pub argv: Vec<String>,
}

/// The deployment profile directory for `--profile`: `deploy/profiles/NAME`, or NAME itself as a directory.
pub fn profile_dir(profile: &str) -> anyhow::Result<PathBuf> {
    let named = Path::new("deploy/profiles").join(profile);
    if !profile.contains('/') && named.is_dir() {
        return Ok(named);
    }
    let dir = Path::new(profile);
    ensure!(
        dir.is_dir(),
        "--profile `{profile}`: neither {} nor {profile} is a directory (run from the repository or install \
         root, or pass the profile's directory)",
        named.display()
    );
    Ok(dir.to_path_buf())
}

/// Checks the request and builds every child's command line, router first; nothing is started.
pub fn plan(args: &UpArgs, common: &CommonArgs) -> anyhow::Result<Vec<Launch>> {
    ensure!(
        common.mode.is_none() && common.listen.is_empty() && common.connect.is_empty(),
        "falcon up: --mode/--listen/--connect would apply to every role; set endpoints in the profile's configs \
         (or one role's with --role-args)"
    );
    let mut roles = Vec::new();
    for name in args.roles.iter().map(|r| r.trim()).filter(|r| !r.is_empty()) {
        let role = UpRole::parse(name)?;
        ensure!(!roles.contains(&role), "role `{name}` is given twice in --roles");
        roles.push(role);
    }
    ensure!(
        !roles.is_empty(),
        "--roles names no role (known: router, sim, agent-arm, agent-base, coordinator, record)"
    );
    // The router first: the others connect to it.
    roles.sort_by_key(|r| *r != UpRole::Router);

    let mut extra: Vec<(UpRole, Vec<String>)> = Vec::new();
    for spec in &args.role_args {
        let (name, rest) = spec.split_once('=').with_context(|| format!("--role-args `{spec}`: expected ROLE=ARGS"))?;
        let role = UpRole::parse(name.trim()).with_context(|| format!("--role-args `{spec}`"))?;
        ensure!(roles.contains(&role), "--role-args for `{}`, which is not in --roles", role.name());
        ensure!(!extra.iter().any(|(r, _)| *r == role), "--role-args for `{}` given twice", role.name());
        extra.push((role, rest.split_whitespace().map(String::from).collect()));
    }

    let profile = profile_dir(&args.profile)?;
    let program_config = args.config.clone().or_else(|| common.config.clone()).unwrap_or(profile.join("falcon.toml"));
    prepare_credentials(&profile, &[profile.join("router.toml"), program_config.clone()])?;
    let mut shared = vec!["--log".to_string(), common.log.clone()];
    if let Some(robot) = &common.robot {
        shared.extend(["--robot".to_string(), robot.clone()]);
    }
    roles
        .into_iter()
        .map(|role| {
            let config = if role == UpRole::Router { profile.join("router.toml") } else { program_config.clone() };
            check_config(role, &config, common)?;
            let extra =
                extra.iter().find(|(r, _)| *r == role).map(|(_, a)| a.clone()).unwrap_or_else(|| role.default_args());
            Ok(Launch { role, argv: role.argv(&config, &shared, &extra), config })
        })
        .collect()
}

/// Refuses a missing or invalid config (or its Zenoh json5) before anything starts, naming the role.
fn check_config(role: UpRole, path: &Path, common: &CommonArgs) -> anyhow::Result<FalconConfig> {
    let mut config = FalconConfig::load(path).with_context(|| format!("role {}", role.name()))?;
    if let Some(robot) = &common.robot {
        config.robot = robot.clone();
    }
    config.validate().with_context(|| format!("role {}", role.name()))?;
    falcon_common::transport::zenoh_config_for(&config.zenoh, role.node_role())
        .with_context(|| format!("role {} ({})", role.name(), path.display()))?;
    Ok(config)
}

/// Writes `PROFILE/credentials` (see the module comment) when one of `configs` reads its Zenoh file from there.
fn prepare_credentials(profile: &Path, configs: &[PathBuf]) -> anyhow::Result<()> {
    let dir = crate::credentials::profile_credentials(profile);
    let absolute = |p: &Path| std::path::absolute(p).unwrap_or_else(|_| p.to_path_buf());
    let uses_dir = configs.iter().any(|path| {
        let file = FalconConfig::load(path).ok().and_then(|c| c.zenoh.config_file);
        file.is_some_and(|f| absolute(&f).starts_with(absolute(&dir)))
    });
    if !uses_dir {
        return Ok(());
    }
    let templates = crate::credentials::Templates::from_profile(profile)?;
    let written = crate::credentials::write(&dir, &templates, false)
        .with_context(|| format!("writing the profile's credentials in {}", dir.display()))?;
    if written.new_passwords {
        eprintln!("up | new per-role Zenoh credentials in {} (this machine only; git-ignored)", dir.display());
    }
    Ok(())
}

/// Where the router will accept TCP connections, to wait for it before starting its clients.
fn router_tcp_address(config: &Path) -> Option<SocketAddr> {
    let config = FalconConfig::load(config).ok()?;
    // `falcon router` listens on tcp/0.0.0.0:7447 when the config names no endpoint.
    let endpoint = config.zenoh.listen.first().cloned().unwrap_or_else(|| "tcp/0.0.0.0:7447".into());
    let addr: SocketAddr = endpoint.strip_prefix("tcp/")?.split('#').next()?.parse().ok()?;
    Some(if addr.ip().is_unspecified() { SocketAddr::from(([127, 0, 0, 1], addr.port())) } else { addr })
}

/// A started child and the threads that copy its output, line by line, behind its role's name.
struct Running {
    role: UpRole,
    child: Child,
    pumps: Vec<JoinHandle<()>>,
}

fn pump(role: String, source: impl Read + Send + 'static, to_stderr: bool) -> JoinHandle<()> {
    std::thread::spawn(move || {
        let mut reader = BufReader::new(source);
        let mut line = Vec::new();
        while matches!(reader.read_until(b'\n', &mut line), Ok(n) if n > 0) {
            let text = String::from_utf8_lossy(&line);
            let text = text.trim_end_matches(['\n', '\r']);
            if to_stderr {
                eprintln!("{role} | {text}");
            } else {
                println!("{role} | {text}");
            }
            line.clear();
        }
    })
}

fn start(exe: &Path, launch: &Launch, width: usize) -> anyhow::Result<Running> {
    let mut command = Command::new(exe);
    command.args(&launch.argv).stdin(Stdio::null()).stdout(Stdio::piped()).stderr(Stdio::piped());
    // Our terminal's signals are ours to forward (see the module comment).
    command.process_group(0);
    if !std::io::stdout().is_terminal() {
        command.env("NO_COLOR", "1");
    }
    let mut child = command.spawn().with_context(|| format!("cannot start {}", launch.role.name()))?;
    let label = format!("{:>width$}", launch.role.name());
    let pumps = vec![
        pump(label.clone(), child.stdout.take().expect("piped"), false),
        pump(label, child.stderr.take().expect("piped"), true),
    ];
    eprintln!(
        "{:>width$} | started {} (pid {}): falcon {}",
        "up",
        launch.role.name(),
        child.id(),
        launch.argv.join(" ")
    );
    Ok(Running { role: launch.role, child, pumps })
}

fn signal(child: &Child, sig: &str) {
    let _ = Command::new("kill").arg(format!("-{sig}")).arg(child.id().to_string()).stderr(Stdio::null()).status();
}

/// Stops every child that still runs: the programs first (so their last hold commands still reach the robot
/// through the router), then the router. Returns each child's exit status.
fn stop_all(running: &mut [Running], timeout: Duration, width: usize) -> Vec<(UpRole, ExitStatus)> {
    let mut statuses = Vec::new();
    for routers in [false, true] {
        let mut group: Vec<&mut Running> =
            running.iter_mut().filter(|r| (r.role == UpRole::Router) == routers).collect();
        for r in group.iter_mut() {
            // Only children still running: an exited child's pid may already belong to another process.
            if matches!(r.child.try_wait(), Ok(None)) {
                signal(&r.child, "TERM");
            }
        }
        let deadline = Instant::now() + timeout;
        for r in group {
            let status = loop {
                match r.child.try_wait() {
                    Ok(Some(status)) => break status,
                    Ok(None) if Instant::now() < deadline => std::thread::sleep(Duration::from_millis(20)),
                    _ => {
                        eprintln!("{:>width$} | {} did not stop within {timeout:?}; killing it", "up", r.role.name());
                        let _ = r.child.kill();
                        break r.child.wait().expect("waiting for a killed child");
                    }
                }
            };
            statuses.push((r.role, status));
        }
    }
    for r in running.iter_mut() {
        for p in r.pumps.drain(..) {
            let _ = p.join();
        }
    }
    statuses
}

/// Runs `falcon up` until a signal or a child's exit.
pub fn run(args: &UpArgs, common: &CommonArgs) -> anyhow::Result<()> {
    ensure!(args.stop_timeout.is_finite() && args.stop_timeout > 0.0, "--stop-timeout must be positive seconds");
    let launches = plan(args, common)?;
    let exe = std::env::current_exe().context("cannot find the falcon executable")?;
    let shutdown = Shutdown::install()?;
    let width = launches.iter().map(|l| l.role.name().len()).max().unwrap_or(2).max(2);
    let stop_timeout = Duration::from_secs_f64(args.stop_timeout);

    let mut running: Vec<Running> = Vec::new();
    let failed = |running: &mut Vec<Running>, why: anyhow::Error| {
        stop_all(running, stop_timeout, width);
        Err(why)
    };
    for launch in &launches {
        match start(&exe, launch, width) {
            Ok(r) => running.push(r),
            Err(e) => return failed(&mut running, e),
        }
        if launch.role == UpRole::Router {
            if let Err(e) = wait_for_router(running.last_mut().unwrap(), &launch.config, &shutdown) {
                return failed(&mut running, e);
            }
        }
    }

    loop {
        if shutdown.requested() {
            eprintln!("{:>width$} | signal received: stopping every role", "up");
            let statuses = stop_all(&mut running, stop_timeout, width);
            let bad: Vec<String> = statuses
                .iter()
                .filter(|(_, s)| !s.success())
                .map(|(role, s)| format!("{} ({s})", role.name()))
                .collect();
            ensure!(bad.is_empty(), "stopped, but not cleanly: {}", bad.join(", "));
            eprintln!("{:>width$} | every role stopped cleanly", "up");
            return Ok(());
        }
        for i in 0..running.len() {
            if let Ok(Some(status)) = running[i].child.try_wait() {
                let role = running[i].role.name();
                eprintln!("{:>width$} | {role} exited unexpectedly ({status}); stopping the others", "up");
                return failed(&mut running, anyhow::anyhow!("{role} exited unexpectedly ({status})"));
            }
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// Waits until the router accepts TCP connections (its clients would otherwise fail to connect), as long as
/// it keeps running. Routers on other transports get a short grace period instead.
fn wait_for_router(router: &mut Running, config: &Path, shutdown: &Shutdown) -> anyhow::Result<()> {
    let Some(addr) = router_tcp_address(config) else {
        std::thread::sleep(Duration::from_millis(500));
        return Ok(());
    };
    let deadline = Instant::now() + Duration::from_secs(15);
    while Instant::now() < deadline && !shutdown.requested() {
        if let Some(status) = router.child.try_wait()? {
            bail!("router exited before listening on {addr} ({status})");
        }
        if TcpStream::connect_timeout(&addr, Duration::from_millis(200)).is_ok() {
            return Ok(());
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    ensure!(shutdown.requested(), "router not listening on {addr} after 15 s");
    Ok(())
}
