//! `falcon-sim`: the simulator's command line.

use std::path::PathBuf;
use std::process::ExitCode;

use crate::episode::{run_with_operators, Operators};
use crate::experts::OperatorProfile;
use crate::render::write_png;
use crate::scene::WorldScene;
use crate::sim::{EpisodeSpec, SimWorld};
use crate::task::TaskDef;
use clap::{Parser, Subcommand};
use falcon_common::cli::{config_or_print, exit_status, init_logging, CommonArgs};
use falcon_common::config::{FalconConfig, SimBase};
use falcon_common::msg::Camera;

#[derive(Parser)]
#[command(
    name = "falcon-sim",
    version,
    about = "FALCON simulator: the embedded default robot and the paper's two tasks"
)]
struct Args {
    #[command(flatten)]
    common: CommonArgs,
    /// How the simulated base follows `a_quad` (overrides `sim.base`): `tracking` (a model of an LLC's
    /// tracking) or `legged` (the legged simulation driven by the learned controller `llc.policy`).
    #[arg(long, value_parser = parse_sim_base)]
    base: Option<SimBase>,
    /// The controller checkpoint the legged base runs (overrides `llc.policy`).
    #[arg(long)]
    llc_policy: Option<PathBuf>,
    #[command(subcommand)]
    command: Command,
}

/// `tracking` or `legged`, for a `--base`-style flag.
pub fn parse_sim_base(s: &str) -> Result<SimBase, String> {
    match s {
        "tracking" => Ok(SimBase::Tracking),
        "legged" => Ok(SimBase::Legged),
        other => Err(format!("unknown base model `{other}` (tracking, legged)")),
    }
}

/// Applies a base-model choice and controller checkpoint from the command line to `config`, and checks it.
pub fn apply_sim_base(
    config: &mut FalconConfig,
    base: Option<SimBase>,
    llc_policy: Option<PathBuf>,
) -> anyhow::Result<()> {
    if let Some(base) = base {
        config.sim.base = base;
    }
    if let Some(dir) = llc_policy {
        config.llc.policy = Some(dir);
    }
    config.validate()?;
    Ok(())
}

#[derive(Subcommand)]
enum Command {
    /// Write each camera's view of an episode's start as PNG.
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
        /// A simulated human drives the base side beside the arm expert: skilled, novice, distracted, shaky or
        /// hesitant (applied to the expert's command directly; `falcon eval-policy --base operator:PROFILE` drives
        /// it through the side's teleop interface beside a policy).
        #[arg(long)]
        tele_base: Option<String>,
        /// A simulated human drives the arm side: a profile as for --tele-base.
        #[arg(long)]
        tele_arm: Option<String>,
    },
    /// Simulator steps per second (single thread), with the three cameras rendering at their rates and without.
    Bench {
        #[arg(long, default_value = "t2")]
        task: String,
        #[arg(long, default_value = "center")]
        region: String,
        #[arg(long, default_value_t = 5)]
        episodes: u64,
        #[arg(long, default_value_t = 96)]
        image_size: u32,
        /// Skip timing the recording path (encode + MCAP write).
        #[arg(long)]
        no_record: bool,
    },
    /// The simulator on Zenoh: states and cameras at the drivers' rates and episode control out, `base/cmd` and
    /// `arm/joint_cmd` in (see `falcon_sim::bridge`). Zenoh's own `--mode` goes before `run`.
    Run {
        #[arg(long, default_value = "t1")]
        task: String,
        #[arg(long, default_value = "center")]
        region: String,
        /// Episode i uses seed + i.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        #[arg(long, default_value_t = 1)]
        episodes: u64,
        /// realtime (100 Hz of wall time) or lockstep (sim time on `clock`, waits for --wait-for each tick).
        #[arg(long, default_value = "realtime")]
        mode: crate::bridge::SimMode,
        #[arg(long, default_value_t = 96)]
        image_size: u32,
        /// Publish no camera frames (states, episode and clock only).
        #[arg(long)]
        no_cameras: bool,
        /// Lockstep: the controllers each tick waits for, comma-separated: base, arm, or none.
        #[arg(long, default_value = "base,arm")]
        wait_for: String,
        /// Lockstep: how long to wait for a controller's answer before stepping without it.
        #[arg(long, default_value_t = 1000)]
        answer_timeout_ms: u64,
    },
    /// Top-down PNG of the room, start regions, Navigation box and expert trunk trajectories (paper Fig. 4).
    Picture {
        #[arg(long, default_value = "t1")]
        task: String,
        /// Expert episodes per start region.
        #[arg(long, default_value_t = 10)]
        episodes: u64,
        #[arg(long, default_value = "top-down.png")]
        out: PathBuf,
        /// Picture side in pixels.
        #[arg(long, default_value_t = crate::picture::DEFAULT_SIZE)]
        size: u32,
    },
}

pub fn main() -> ExitCode {
    main_from(std::env::args_os())
}

/// [`main`] with explicit arguments (the first is the program name), for launchers such as `falcon demo`.
pub fn main_from<I, T>(argv: I) -> ExitCode
where
    I: IntoIterator<Item = T>,
    T: Into<std::ffi::OsString> + Clone,
{
    let args = Args::parse_from(argv);
    init_logging(&args.common.log);
    exit_status("falcon-sim", run(args))
}

fn run(args: Args) -> anyhow::Result<()> {
    let Some(mut config) = config_or_print(&args.common)? else { return Ok(()) };
    apply_sim_base(&mut config, args.base, args.llc_policy.clone())?;
    match args.command {
        Command::Cameras { task, region, seed, size, out } => {
            std::fs::create_dir_all(&out)?;
            let spec = EpisodeSpec { task: TaskDef::load(&task)?, region, seed };
            let world = SimWorld::from_config(&spec, &config)?;
            let mut scene = WorldScene::new(&world);
            for camera in Camera::ALL {
                let frame = scene.render(&world, camera, size, 0, 0);
                let path = out.join(format!("{}-{}-{}.png", task, camera.name(), size));
                write_png(&path, frame.width, frame.height, &frame.rgb8)?;
                println!("wrote {}", path.display());
            }
            Ok(())
        }
        Command::Experts { task, region, episodes, tele_base, tele_arm } => {
            let def = TaskDef::load(&task)?;
            let profile = |name: &Option<String>| -> anyhow::Result<Option<OperatorProfile>> {
                name.as_ref().map(|n| OperatorProfile::parse(n)).transpose()
            };
            let operators = Operators { base: profile(&tele_base)?, arm: profile(&tele_arm)?, ..Operators::default() };
            let mut successes = 0;
            let mut succeeded = vec![0u64; def.stages().len()];
            for seed in 0..episodes {
                let spec = EpisodeSpec { task: def.clone(), region: region.clone(), seed };
                let r = run_with_operators(&spec, &config, operators, None)?;
                successes += r.success as u64;
                for (n, stage) in succeeded.iter_mut().zip(def.stages()) {
                    *n += r.succeeded(stage.name()) as u64;
                }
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
            print!("{}", stage_table(&format!("{task} {region}"), &def, &succeeded, successes, episodes));
            Ok(())
        }
        Command::Bench { task, region, episodes, image_size, no_record } => {
            let options = crate::bench::BenchOptions { task, region, episodes, image_size, record: !no_record };
            print!("{}", crate::bench::run(&options, &config)?);
            Ok(())
        }
        Command::Run { task, region, seed, episodes, mode, image_size, no_cameras, wait_for, answer_timeout_ms } => {
            let mut options = crate::bridge::BridgeOptions::new(TaskDef::load(&task)?, mode);
            options.region = region;
            options.seed = seed;
            options.episodes = episodes;
            options.image_size = image_size;
            options.cameras = !no_cameras;
            options.wait_for = crate::bridge::Controller::parse_list(&wait_for).map_err(anyhow::Error::msg)?;
            options.answer_timeout = std::time::Duration::from_millis(answer_timeout_ms);
            crate::bridge::run_command(&config, &options)
        }
        Command::Picture { task, episodes, out, size } => {
            let def = TaskDef::load(&task)?;
            let summary = crate::picture::picture(&def, episodes, &out, size, &config)?;
            print!("{summary}");
            println!("colour key:\n{}", crate::picture::colour_key(&def));
            Ok(())
        }
    }
}

/// Stage-wise successes (each stage scored on its own) and task success over `episodes` episodes.
fn stage_table(title: &str, task: &TaskDef, succeeded: &[u64], successes: u64, episodes: u64) -> String {
    let pct = |k: u64| if episodes == 0 { 0.0 } else { 100.0 * k as f64 / episodes as f64 };
    let row = |name: &str, k: u64| format!("  {name:<14} {:>9} {:>6.0}%\n", format!("{k}/{episodes}"), pct(k));
    let mut out = format!("{title}: {episodes} episodes\n  {:<14} {:>9} {:>7}\n", "stage", "succeeded", "rate");
    for (stage, &k) in task.stages().iter().zip(succeeded) {
        out += &row(stage.name(), k);
    }
    let needs: Vec<&str> = task.success_stages().iter().map(|s| s.name()).collect();
    out += &row("task success", successes);
    out += &format!("  (task success: {})\n", needs.join(" + "));
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_experts_table_counts_each_stage_and_the_task() {
        let t2 = TaskDef::load("t2").unwrap();
        let text = stage_table("t2 center", &t2, &[3, 4, 4], 4, 4);
        assert!(text.contains("Navigation") && text.contains("3/4") && text.contains("75%"), "{text}");
        assert!(text.contains("task success") && text.contains("Place Toy + Close Drawer"), "{text}");
        assert_eq!(text.matches("4/4").count(), 3, "{text}");
    }
}
