//! `falcon-sim`: the simulator's command line.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};
use falcon_common::cli::{config_or_print, exit_status, init_logging, CommonArgs};
use falcon_common::msg::Camera;
use falcon_sim::episode::run_experts;
use falcon_sim::render::write_png;
use falcon_sim::scene::WorldScene;
use falcon_sim::sim::{EpisodeSpec, SimWorld};
use falcon_sim::task::TaskDef;

#[derive(Parser)]
#[command(
    name = "falcon-sim",
    version,
    about = "FALCON simulator: the embedded default robot and the paper's two tasks"
)]
struct Args {
    #[command(flatten)]
    common: CommonArgs,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Write each camera's view of an episode's start (and after `--seconds` of the experts) as PNG.
    Cameras {
        #[arg(long, default_value = "t1")]
        task: String,
        #[arg(long, default_value = "center")]
        region: String,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        #[arg(long, default_value_t = 96)]
        size: u32,
        #[arg(long, default_value = "camera-views")]
        out: PathBuf,
    },
    /// Run the scripted experts in-process and print the stage-wise result of each episode.
    Experts {
        #[arg(long, default_value = "t2")]
        task: String,
        #[arg(long, default_value = "center")]
        region: String,
        #[arg(long, default_value_t = 10)]
        episodes: u64,
    },
}

fn main() -> ExitCode {
    let args = Args::parse();
    init_logging(&args.common.log);
    exit_status("falcon-sim", run(args))
}

fn run(args: Args) -> anyhow::Result<()> {
    let Some(config) = config_or_print(&args.common)? else { return Ok(()) };
    match args.command {
        Command::Cameras { task, region, seed, size, out } => {
            std::fs::create_dir_all(&out)?;
            let spec = EpisodeSpec { task: TaskDef::load(&task)?, region, seed };
            let world = SimWorld::new(&spec, config.limits.base.clone())?;
            let mut scene = WorldScene::new(&world);
            for camera in Camera::ALL {
                let frame = scene.render(&world, camera, size, 0, 0);
                let path = out.join(format!("{}-{}-{}.png", task, camera.name(), size));
                write_png(&path, frame.width, frame.height, &frame.rgb8)?;
                println!("wrote {}", path.display());
            }
            Ok(())
        }
        Command::Experts { task, region, episodes } => {
            let def = TaskDef::load(&task)?;
            let mut successes = 0;
            for seed in 0..episodes {
                let spec = EpisodeSpec { task: def.clone(), region: region.clone(), seed };
                let r = run_experts(&spec, &config)?;
                successes += r.success as u64;
                let stages: Vec<String> = r
                    .stages
                    .iter()
                    .map(|s| format!("{}:{}@{:.1}s", s.stage, if s.success { "ok" } else { "FAIL" }, s.at_s))
                    .collect();
                println!(
                    "seed {seed:3} {} {:5.1}s  {}  ({})",
                    if r.success { "success" } else { "failure" },
                    r.duration_s,
                    stages.join(" "),
                    r.reason
                );
            }
            println!("{task} {region}: {successes}/{episodes} episodes succeeded");
            Ok(())
        }
    }
}
