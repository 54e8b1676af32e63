//! `falcon teleop --side arm|base`: an operator beside a side's running policy. It sends the operator's input
//! to the side's agent under its own identity (`teleop-arm` / `teleop-base`) at 50 Hz, engaged or not; the
//! agent gives the side to the operator while it is engaged and heard, and back to the policy when it lets go
//! or its process dies ([`crate::takeover`]). Estop and quit are handled here, and the terminal view shows
//! what the side reports.

use std::ffi::OsString;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{Duration, Instant};

use clap::{CommandFactory, FromArgMatches, Parser};
use falcon_common::cli::Shutdown;
use falcon_common::cli::{config_or_print, exit_status, init_logging, init_logging_to_file, CommonArgs, Runtime};
use falcon_common::msg::{OperatorInput, SideStatus, MAX_OPERATOR_EVENTS};
use falcon_common::transport::{Latest, Publisher};
use falcon_common::FalconConfig;

use super::input::{open_input, TeleopEvent};
use super::session::TeleopSession;
use super::view::{render, Screen, ViewContext};
use crate::pace::Pacer;
use crate::side::Side;

/// The operator's send rate: well inside `safety.operator_timeout_ms` at its default.
const SEND_HZ: f64 = 50.0;
/// How often the terminal view is redrawn.
const VIEW_PERIOD: Duration = Duration::from_millis(200);

#[derive(Debug, Parser)]
pub struct OperatorArgs {
    #[command(flatten)]
    pub common: CommonArgs,
    /// The side to operate: arm or base.
    #[arg(long)]
    pub side: String,
    /// keyboard, gamepad, or script:PATH (a script takes over with `engage=1` and hands back with `engage=0`).
    #[arg(long, default_value = "keyboard")]
    pub input: String,
    /// Take the side over at once instead of on the first Tab.
    #[arg(long)]
    pub engage: bool,
    /// No terminal view (logs stay on stderr).
    #[arg(long)]
    pub no_view: bool,
    /// Where the log goes while the view is up (default: falcon-teleop-SIDE.log in the working directory).
    #[arg(long)]
    pub log_file: Option<PathBuf>,
}

/// Parses `argv` as `falcon teleop` for side `S` and runs the operator until quit or shutdown.
pub fn main_from<S: Side, I, T>(argv: I) -> ExitCode
where
    I: IntoIterator<Item = T>,
    T: Into<OsString> + Clone,
{
    let command = OperatorArgs::command().name("falcon teleop").about("Take a side over from its running policy");
    let args = match command.try_get_matches_from(argv).and_then(|m| OperatorArgs::from_arg_matches(&m)) {
        Ok(args) => args,
        Err(e) => e.exit(),
    };
    let view = !args.no_view && wants_view();
    let log_file = args.log_file.clone().unwrap_or_else(|| default_log_file(S::NAME));
    if view {
        init_logging_to_file(&args.common.log, &log_file);
    } else {
        init_logging(&args.common.log);
    }
    exit_status("falcon teleop", start::<S>(args, view.then_some(log_file)))
}

/// Where an operator's program logs while its terminal view is up, unless told otherwise.
pub fn default_log_file(side: &str) -> PathBuf {
    format!("falcon-teleop-{side}.log").into()
}

/// Whether a program should draw the operator's view: stdout is a terminal.
pub fn wants_view() -> bool {
    std::io::IsTerminal::is_terminal(&std::io::stdout())
}

fn start<S: Side>(args: OperatorArgs, log_file: Option<PathBuf>) -> anyhow::Result<()> {
    anyhow::ensure!(args.side == S::NAME, "--side {} is not this side ({})", args.side, S::NAME);
    let Some(config) = config_or_print(&args.common)? else { return Ok(()) };
    let input = open_input(&args.input)?;
    let rt = Runtime::start(config, S::TELEOP_ROLE, Shutdown::install()?)?;
    let screen = log_file.as_ref().and_then(|_| Screen::open());
    let context = view_context::<S>(&rt.config, &args.input, log_file.map(|p| p.display().to_string()));
    run_operator::<S>(&rt, TeleopSession::new(&rt.node, input)?, args.engage, screen, context)
}

/// What the view knows besides the side's status: limits, phase names, the key map.
pub fn view_context<S: Side>(config: &FalconConfig, input: &str, log_file: Option<String>) -> ViewContext {
    let phases = falcon_tasks::Task::load(&config.coordinator.task)
        .map(|t| t.phases.iter().map(|p| p.name.clone()).collect())
        .unwrap_or_default();
    ViewContext {
        side: S::NAME.into(),
        input: input.into(),
        limits: S::command_limits(config),
        phases,
        key_map: S::KEY_MAP.iter().map(|k| k.to_string()).chain(["Tab take over / hand back".into()]).collect(),
        log_file,
        ..ViewContext::default()
    }
}

/// The operator's loop: poll the input, send what it says at 50 Hz, redraw the view; on exit hand back.
pub fn run_operator<S: Side>(
    rt: &Runtime,
    mut session: TeleopSession,
    engage: bool,
    mut screen: Option<Screen>,
    mut context: ViewContext,
) -> anyhow::Result<()> {
    let node = &rt.node;
    let clock = node.clock().clone();
    let out: Publisher<OperatorInput> = node.publisher(S::operator_key(node.keys()))?;
    let (status, _sub): (Latest<SideStatus>, _) = node.subscribe_latest(S::status_key(node.keys()))?;
    let mut pacer = Pacer::new(&clock, SEND_HZ);
    let mut engaged = engage;
    let mut seq = 0;
    // This run's identity: the wall time it started and the process id.
    let run_id = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_nanos() as u64)
        ^ u64::from(std::process::id()) << 32;
    let mut last_view = Instant::now() - VIEW_PERIOD;
    tracing::info!(side = S::NAME, engaged, "operator up");
    while let Some(now) = pacer.wait(&clock, &rt.shutdown) {
        let mut events = Vec::new();
        for event in session.poll(now, &rt.shutdown)? {
            let was = engaged;
            match event {
                TeleopEvent::Engage(on) => engaged = on,
                TeleopEvent::ToggleEngage => engaged = !engaged,
                other => events.extend(other.to_wire()),
            }
            if was != engaged {
                tracing::info!(side = S::NAME, engaged, "operator {}", if engaged { "engaged" } else { "let go" });
            }
        }
        // A burst beyond one message's bound goes out over consecutive messages of the same tick.
        let mut chunks: Vec<Vec<_>> = events.chunks(MAX_OPERATOR_EVENTS).map(<[_]>::to_vec).collect();
        if chunks.is_empty() {
            chunks.push(Vec::new());
        }
        for chunk in chunks {
            seq += 1;
            out.put(&OperatorInput { session: run_id, seq, stamp_ns: now, engaged, events: chunk })?;
        }
        if let Some(screen) = screen.as_mut().filter(|_| last_view.elapsed() >= VIEW_PERIOD) {
            last_view = Instant::now();
            let latest = status.get();
            context.engaged = Some(engaged);
            context.estop = session.estop_engaged();
            context.status_age_ms = latest.as_ref().map(|(_, at)| clock.now_ns().saturating_sub(*at) as f32 / 1e6);
            screen.draw(&render(&context, latest.as_ref().map(|(s, _)| s)))?;
        }
    }
    // Let go explicitly, so the side hands back at once rather than after the operator timeout.
    for _ in 0..3 {
        seq += 1;
        out.put(&OperatorInput { session: run_id, seq, stamp_ns: clock.now_ns(), engaged: false, events: Vec::new() })?;
        std::thread::sleep(Duration::from_millis(10));
    }
    tracing::info!(side = S::NAME, "operator stopped; the side is handed back");
    Ok(())
}
