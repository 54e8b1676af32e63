//! Stands in for the robot's sensors (and, with --latent-hz, for the coordinator) in integration tests.

use std::time::Duration;

use clap::Parser;
use falcon_common::cli::{init_logging, CommonArgs, Runtime, Shutdown};
use falcon_common::msg::Camera;
use falcon_common::Role;
use falcon_tests::rig::{run_garbage, run_streams, RigOptions};

#[derive(Parser)]
struct Args {
    #[command(flatten)]
    common: CommonArgs,
    /// Do not publish cameras and states.
    #[arg(long)]
    no_sensors: bool,
    /// Publish a stand-in z_t at this rate.
    #[arg(long)]
    latent_hz: Option<f64>,
    /// Image side in pixels.
    #[arg(long, default_value_t = 32)]
    image_side: u32,
    /// Stall one camera after some seconds, e.g. `wrist:3`.
    #[arg(long)]
    stall: Option<String>,
    /// Instead of streams: publish garbage on every key for this many seconds, then exit.
    #[arg(long)]
    garbage_secs: Option<f64>,
}

fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    init_logging(&args.common.log);
    let rt = Runtime::start(args.common.resolve()?, Role::Tool, Shutdown::install()?)?;
    if let Some(secs) = args.garbage_secs {
        let sent = run_garbage(&rt.node, Duration::from_secs_f64(secs), 100.0, 7)?;
        println!("garbage sent: {sent}");
        return Ok(());
    }
    let stall = match &args.stall {
        Some(spec) => {
            let (name, secs) = spec.split_once(':').ok_or_else(|| anyhow::anyhow!("--stall CAMERA:SECONDS"))?;
            let camera = Camera::parse(name).ok_or_else(|| anyhow::anyhow!("unknown camera `{name}`"))?;
            Some((camera, Duration::from_secs_f64(secs.parse()?)))
        }
        None => None,
    };
    let opts = RigOptions { sensors: !args.no_sensors, stall, latent_hz: args.latent_hz, image_side: args.image_side };
    run_streams(&rt.node, &opts, || rt.shutdown.requested())
}
