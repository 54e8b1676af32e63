//! Command-line pieces every binary shares: config resolution, logging, shutdown, node start-up.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use crate::clock::{Clock, SimTime};
use crate::config::{ClockSource, FalconConfig, ZenohMode};
use crate::keys::Role;
use crate::msg::ClockTick;
use crate::transport::{Node, Subscription};

/// Flags common to every FALCON program.
#[derive(Debug, Clone, clap::Args)]
pub struct CommonArgs {
    /// TOML config file (see config/falcon.example.toml). Defaults apply without one.
    #[arg(long, env = "FALCON_CONFIG")]
    pub config: Option<PathBuf>,
    /// Robot namespace (overrides `robot`): keys live under falcon/{robot}/.
    #[arg(long)]
    pub robot: Option<String>,
    /// Zenoh mode (overrides `zenoh.mode`).
    #[arg(long, value_parser = parse_mode)]
    pub mode: Option<ZenohMode>,
    /// Zenoh endpoint to listen on, repeatable (overrides `zenoh.listen`), e.g. tcp/0.0.0.0:7447.
    #[arg(long)]
    pub listen: Vec<String>,
    /// Zenoh endpoint to connect to, repeatable (overrides `zenoh.connect`), e.g. tcp/10.0.0.2:7447.
    #[arg(long)]
    pub connect: Vec<String>,
    /// Print the effective configuration as TOML and exit.
    #[arg(long)]
    pub print_config: bool,
    /// Log filter (tracing env-filter syntax); RUST_LOG wins when set.
    #[arg(long, default_value = "info,zenoh=warn,k=warn")]
    pub log: String,
}

fn parse_mode(s: &str) -> Result<ZenohMode, String> {
    match s {
        "peer" => Ok(ZenohMode::Peer),
        "client" => Ok(ZenohMode::Client),
        "router" => Ok(ZenohMode::Router),
        other => Err(format!("unknown Zenoh mode `{other}` (peer, client, router)")),
    }
}

impl CommonArgs {
    /// The config file (or defaults) with command-line overrides applied, validated.
    pub fn resolve(&self) -> anyhow::Result<FalconConfig> {
        let mut config = match &self.config {
            Some(path) => FalconConfig::load(path)?,
            None => FalconConfig::default(),
        };
        if let Some(robot) = &self.robot {
            config.robot = robot.clone();
        }
        if let Some(mode) = self.mode {
            config.zenoh.mode = mode;
        }
        if !self.listen.is_empty() {
            config.zenoh.listen = self.listen.clone();
        }
        if !self.connect.is_empty() {
            config.zenoh.connect = self.connect.clone();
        }
        config.validate()?;
        Ok(config)
    }
}

pub fn init_logging(filter: &str) {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(filter));
    let _ = tracing_subscriber::fmt().with_env_filter(filter).with_target(false).try_init();
}

/// Logging into `path` (appended, no colours) instead of stderr: for programs that draw a terminal view, which
/// log lines would break.
pub fn init_logging_to_file(filter: &str, path: &std::path::Path) {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(filter));
    match std::fs::OpenOptions::new().create(true).append(true).open(path) {
        Ok(file) => {
            let _ = tracing_subscriber::fmt()
                .with_env_filter(filter)
                .with_target(false)
                .with_ansi(false)
                .with_writer(std::sync::Mutex::new(file))
                .try_init();
        }
        Err(e) => {
            eprintln!("cannot open the log file {}: {e}; logging to stderr", path.display());
            init_logging(&filter.to_string());
        }
    }
}

/// Set on SIGINT/SIGTERM; loops poll it and bring their drivers to a hold before returning.
#[derive(Debug, Clone, Default)]
pub struct Shutdown(Arc<AtomicBool>);

impl Shutdown {
    /// Installs the signal handler (once per process).
    pub fn install() -> anyhow::Result<Self> {
        let flag = Shutdown::default();
        let setter = flag.clone();
        ctrlc::set_handler(move || {
            if setter.0.swap(true, Ordering::SeqCst) {
                // Second signal: the user insists.
                std::process::exit(130);
            }
        })?;
        Ok(flag)
    }

    pub fn requested(&self) -> bool {
        self.0.load(Ordering::SeqCst)
    }

    pub fn request(&self) {
        self.0.store(true, Ordering::SeqCst);
    }
}

/// A started program: its node, config and shutdown flag. Dropping it (every program's exit path) closes the
/// node's session, which first flushes what the program still has queued (see `Node`'s `Drop`).
pub struct Runtime {
    // Fields drop in order: the clock subscription before the node whose session it lives on.
    _clock_subscription: Option<Subscription>,
    pub node: Node,
    pub config: FalconConfig,
    pub shutdown: Shutdown,
}

impl Runtime {
    /// Opens the node with the clock the config asks for (sim time follows the `clock` key).
    pub fn start(config: FalconConfig, role: Role, shutdown: Shutdown) -> anyhow::Result<Runtime> {
        let (clock, sim) = match config.clock.source {
            ClockSource::Wall => (Clock::Wall, None),
            ClockSource::Sim => {
                let t = SimTime::default();
                (Clock::Sim(t.clone()), Some(t))
            }
        };
        let node = Node::open(&config, role, clock)?;
        let clock_subscription = match sim {
            Some(t) => Some(node.subscribe(node.keys().clock(), move |tick: ClockTick| {
                if !t.advance_to(tick.sim_time_ns) {
                    tracing::debug!("ignoring clock tick from the past");
                }
            })?),
            None => None,
        };
        Ok(Runtime { node, config, shutdown, _clock_subscription: clock_subscription })
    }
}

/// The resolved config, or None after printing it for `--print-config`.
pub fn config_or_print(common: &CommonArgs) -> anyhow::Result<Option<FalconConfig>> {
    let config = common.resolve()?;
    if common.print_config {
        print!("{}", config.to_toml());
        return Ok(None);
    }
    Ok(Some(config))
}

/// Maps a program's result to its exit status, printing the whole error chain (exit 2 on error).
pub fn exit_status(program: &str, result: anyhow::Result<()>) -> std::process::ExitCode {
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("{program}: {e:#}");
            std::process::ExitCode::from(2)
        }
    }
}
