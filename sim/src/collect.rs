//! Demonstration collection: the scripted experts run in-process (exactly as [`episode::run_experts`]), the
//! tri-camera rig renders at its rates, and every stream goes into one MCAP file per episode with the real
//! wire encoding and key names, so a recording reads like one made by `falcon record` on the robot.
//!
//! Streams (log time = simulated time in ns, one world step = 10 ms):
//!
//! | key | message | rate |
//! |---|---|---|
//! | `cam/wrist`, `cam/head` | `CameraFrame` | 15 Hz |
//! | `cam/body` | `CameraFrame` | 60 Hz |
//! | `arm/state`, `base/state` | `ArmState`, `BaseState` | 50 Hz |
//! | `base/cmd` | `BaseCommand` the base expert sent (source `Policy`) | 50 Hz |
//! | `arm/target` | the arm driver's interpolated set-point | 100 Hz |
//! | `arm/joint_cmd` | `ArmJointCommand` (IK of the set-point) | 100 Hz |
//! | `episode` | `EpisodeControl::Reset` at the start, `Result` with the stages at the end | |
//!
//! The episode's outcome goes into the file's metadata (extras `instruction`, `success`, `reason`), which is
//! written before the first message; the experts are deterministic per seed, so each episode is first run
//! without sensors to learn its outcome, then run again while recording (and the two must agree).

use std::fmt;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::Context;
use falcon_common::codec::WireMessage;
use falcon_common::config::FalconConfig;
use falcon_common::msg::{BaseCommand, Camera, CameraFrame, CommandSource, EpisodeControl};
use falcon_common::{encode, Keys};
use falcon_record::{episode_file_name, EpisodeMeta, EpisodeWriter, WriteStats};

use crate::episode::{self, step_ns, EpisodeReport, Operators, Tick};
use crate::scene::WorldScene;
use crate::sim::{EpisodeSpec, SimWorld, DT};
use crate::task::TaskDef;

/// Default square image side of every camera, pixels.
pub const DEFAULT_IMAGE_SIZE: u32 = 96;
/// Proprioception rate: every `STATE_EVERY` world steps (50 Hz).
pub const STATE_EVERY: u64 = 2;

/// Frame rate of each camera of the rig (paper Sec. IV-B).
pub fn camera_rate_hz(camera: Camera) -> u64 {
    match camera {
        Camera::Wrist | Camera::Head => 15,
        Camera::Body => 60,
    }
}

/// When each camera is due on the 100 Hz world clock: frame `n` of a camera at `r` Hz is taken on the first
/// world step at or after `n / r` seconds, so over any second a camera delivers exactly `r` frames.
#[derive(Debug, Clone, Default)]
pub struct CameraClock {
    taken: [u64; 3],
}

impl CameraClock {
    pub fn new() -> Self {
        Self::default()
    }

    /// The cameras due on world step `steps` (call once per step, in order); marks them taken.
    pub fn due(&mut self, steps: u64) -> Vec<Camera> {
        let steps_per_s = (1.0 / DT).round() as u64;
        let mut due = Vec::new();
        for (i, camera) in Camera::ALL.into_iter().enumerate() {
            // Frames whose time has come by this step: floor(steps * rate / 100) + 1.
            let by_now = steps * camera_rate_hz(camera) / steps_per_s + 1;
            if self.taken[i] < by_now {
                self.taken[i] = by_now;
                due.push(camera);
            }
        }
        due
    }
}

/// One recorded episode.
#[derive(Debug, Clone)]
pub struct CollectedEpisode {
    pub report: EpisodeReport,
    pub file: WriteStats,
    /// Frames written per camera, indexed like [`Camera::ALL`].
    pub frames: [u64; 3],
    /// Wall time of the recorded run (rendering, encoding, writing), seconds.
    pub wall_s: f64,
}

/// What a collection produced: per episode its report and file, and the stage-wise success of the experts.
#[derive(Debug, Clone)]
pub struct CollectSummary {
    pub task: String,
    pub region: String,
    pub first_seed: u64,
    pub image_size: u32,
    pub out_dir: PathBuf,
    /// The task's stages in order.
    pub stages: Vec<String>,
    /// Per stage (same order): how many episodes reached (succeeded at) it.
    pub reached: Vec<u64>,
    pub episodes: Vec<CollectedEpisode>,
    /// Wall time of the whole collection (both runs of every episode), seconds.
    pub wall_s: f64,
}

impl CollectSummary {
    pub fn successes(&self) -> u64 {
        self.episodes.iter().filter(|e| e.report.success).count() as u64
    }

    pub fn file_bytes(&self) -> u64 {
        self.episodes.iter().map(|e| e.file.file_bytes).sum()
    }

    pub fn simulated_s(&self) -> f64 {
        self.episodes.iter().map(|e| e.report.duration_s as f64).sum()
    }

    /// Episodes that succeeded at `stage`.
    pub fn succeeded(&self, stage: &str) -> Option<u64> {
        self.stages.iter().position(|s| s == stage).map(|i| self.reached[i])
    }
}

impl fmt::Display for CollectSummary {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let n = self.episodes.len() as u64;
        let pct = |k: u64| if n == 0 { 0.0 } else { 100.0 * k as f64 / n as f64 };
        writeln!(
            f,
            "{} {}: {n} episodes (seeds {}..={}), {s}x{s} cameras -> {}",
            self.task,
            self.region,
            self.first_seed,
            (self.first_seed + n).saturating_sub(1),
            self.out_dir.display(),
            s = self.image_size
        )?;
        writeln!(f, "  {:<14} {:>9} {:>7}", "stage", "reached", "rate")?;
        for (stage, &k) in self.stages.iter().zip(&self.reached) {
            writeln!(f, "  {:<14} {:>9} {:>6.0}%", stage, format!("{k}/{n}"), pct(k))?;
        }
        let ok = self.successes();
        writeln!(f, "  {:<14} {:>9} {:>6.0}%", "task success", format!("{ok}/{n}"), pct(ok))?;
        let mb = self.file_bytes() as f64 / 1e6;
        let per = if n == 0 { 0.0 } else { 1.0 / n as f64 };
        writeln!(
            f,
            "  files: {mb:.1} MB ({:.2} MB/episode); simulated {:.0} s in {:.1} s wall ({:.2} s/episode, {:.1}x real time)",
            mb * per,
            self.simulated_s(),
            self.wall_s,
            self.wall_s * per,
            if self.wall_s > 0.0 { self.simulated_s() / self.wall_s } else { 0.0 }
        )
    }
}

/// Runs `episodes` expert episodes of `task` from `region` (seeds `first_seed..`) and records each into
/// `out_dir/episode-{index:06}-{task}-seed{seed}.mcap` (existing files of the same name are replaced).
pub fn collect(
    task: &TaskDef,
    region: &str,
    episodes: u64,
    first_seed: u64,
    out_dir: &Path,
    image_size: u32,
    config: &FalconConfig,
) -> anyhow::Result<CollectSummary> {
    collect_with(task, region, episodes, first_seed, out_dir, image_size, config, Operators::default())
}

/// [`collect`] with simulated operators or a perturbed base execution (DART) in the loop.
#[allow(clippy::too_many_arguments)]
pub fn collect_with(
    task: &TaskDef,
    region: &str,
    episodes: u64,
    first_seed: u64,
    out_dir: &Path,
    image_size: u32,
    config: &FalconConfig,
    operators: Operators,
) -> anyhow::Result<CollectSummary> {
    anyhow::ensure!(
        (1..=falcon_common::msg::MAX_IMAGE_SIDE).contains(&image_size),
        "image size {image_size} outside 1..={}",
        falcon_common::msg::MAX_IMAGE_SIDE
    );
    task.region(region)?;
    let keys = Keys::new(&config.robot)?;
    std::fs::create_dir_all(out_dir).with_context(|| format!("creating {}", out_dir.display()))?;
    let started = Instant::now();
    let stages: Vec<String> = task.stages().iter().map(|s| s.name().to_string()).collect();
    let mut reached = vec![0u64; stages.len()];
    let mut collected = Vec::new();
    let bar = progress_bar(episodes, &format!("collect {} {region}", task.id));
    for index in 0..episodes {
        let seed = first_seed + index;
        let spec = EpisodeSpec { task: task.clone(), region: region.to_string(), seed };
        let episode = record_episode(&spec, index, out_dir, image_size, &keys, config, operators)?;
        for (i, stage) in stages.iter().enumerate() {
            reached[i] += episode.report.succeeded(stage) as u64;
        }
        collected.push(episode);
        let ok = collected.iter().filter(|e| e.report.success).count();
        bar.set_message(format!("{ok} succeeded"));
        bar.inc(1);
    }
    bar.finish_and_clear();
    Ok(CollectSummary {
        task: task.id.clone(),
        region: region.to_string(),
        first_seed,
        image_size,
        out_dir: out_dir.to_path_buf(),
        stages,
        reached,
        episodes: collected,
        wall_s: started.elapsed().as_secs_f64(),
    })
}

/// Writes one message with the wire codec.
fn put<T: WireMessage>(writer: &mut EpisodeWriter, topic: &str, log_time_ns: u64, msg: &T) -> anyhow::Result<()> {
    let bytes = encode(msg).with_context(|| format!("encoding a message for {topic}"))?;
    writer.write(topic, T::KIND, log_time_ns, &bytes)
}

/// The episode progress bar of collection and evaluation.
pub fn progress_bar(episodes: u64, prefix: &str) -> indicatif::ProgressBar {
    let bar = indicatif::ProgressBar::new(episodes);
    bar.set_style(
        indicatif::ProgressStyle::with_template("{prefix} [{bar:30}] {pos}/{len} episodes, {msg} ({eta} left)")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar())
            .progress_chars("=> "),
    );
    bar.set_prefix(prefix.to_string());
    bar
}

/// The tri-camera rig on the world clock: renders the cameras due on each step at their rates.
pub struct RigRenderer {
    image_size: u32,
    scene: Option<WorldScene>,
    clock: CameraClock,
    /// Frames rendered per camera, indexed like [`Camera::ALL`].
    pub frames: [u64; 3],
    /// Seconds spent rendering per camera, indexed like [`Camera::ALL`].
    pub render_s: [f64; 3],
}

impl RigRenderer {
    pub fn new(image_size: u32) -> Self {
        Self { image_size, scene: None, clock: CameraClock::new(), frames: [0; 3], render_s: [0.0; 3] }
    }

    /// The frames due on this world step (call once per step, in order), stamped `stamp_ns`.
    pub fn render_due(&mut self, world: &SimWorld, stamp_ns: u64) -> Vec<CameraFrame> {
        let due = self.clock.due(world.steps);
        if due.is_empty() {
            return Vec::new();
        }
        let scene = self.scene.get_or_insert_with(|| WorldScene::new(world));
        scene.update(world);
        let mut out = Vec::with_capacity(due.len());
        for camera in due {
            let i = Camera::ALL.iter().position(|&c| c == camera).expect("a rig camera");
            let started = Instant::now();
            out.push(scene.render(world, camera, self.image_size, self.frames[i], stamp_ns));
            self.render_s[i] += started.elapsed().as_secs_f64();
            self.frames[i] += 1;
        }
        out
    }
}

/// Streams one episode's sensors and commands into a writer: the per-step observer of a recorded run.
struct EpisodeRecorder<'k> {
    keys: &'k Keys,
    rig: RigRenderer,
    state_seq: u64,
    base_seq: u64,
    ticks: u64,
}

impl<'k> EpisodeRecorder<'k> {
    fn new(keys: &'k Keys, image_size: u32) -> Self {
        Self { keys, rig: RigRenderer::new(image_size), state_seq: 0, base_seq: 0, ticks: 0 }
    }

    fn observe(&mut self, tick: &Tick, writer: &mut EpisodeWriter) -> anyhow::Result<()> {
        let (world, t) = (tick.world, tick.stamp_ns);
        self.ticks += 1;
        for frame in self.rig.render_due(world, t) {
            put(writer, &self.keys.camera(frame.camera), t, &frame)?;
        }
        if world.steps % STATE_EVERY == 0 {
            put(writer, &self.keys.arm_state(), t, &world.arm_state(self.state_seq, t))?;
            put(writer, &self.keys.base_state(), t, &world.base_state(self.state_seq, t))?;
            self.state_seq += 1;
        }
        if let Some(a_quad) = tick.base_cmd {
            let cmd = BaseCommand::from_array(self.base_seq, t, CommandSource::Policy, a_quad);
            put(writer, &self.keys.base_cmd(), t, &cmd)?;
            self.base_seq += 1;
        }
        if let Some(setpoint) = tick.arm_setpoint {
            put(writer, &self.keys.arm_target(), t, setpoint)?;
        }
        if let Some(cmd) = tick.arm_joint_cmd {
            put(writer, &self.keys.arm_joint_cmd(), t, cmd)?;
        }
        Ok(())
    }
}

/// Runs and records one episode (after a sensor-less run that learns its outcome for the metadata).
pub fn record_episode(
    spec: &EpisodeSpec,
    episode_id: u64,
    out_dir: &Path,
    image_size: u32,
    keys: &Keys,
    config: &FalconConfig,
    operators: Operators,
) -> anyhow::Result<CollectedEpisode> {
    let outcome = episode::run_with_operators(spec, config, operators, None)?;
    let started = Instant::now();
    let task = &spec.task;
    let extra = [
        ("instruction", task.instruction.clone()),
        ("success", outcome.success.to_string()),
        ("reason", outcome.reason.clone()),
        ("robot", config.robot.clone()),
        ("image_size", image_size.to_string()),
        ("recorder", "falcon collect (scripted experts)".to_string()),
        ("base_perturbation", serde_json::to_string(&operators.base_perturbation).unwrap_or_default()),
        ("arm_plan", operators.arm_plan.name().to_string()),
    ];
    let meta = EpisodeMeta {
        episode_id,
        task_id: task.id.clone(),
        seed: spec.seed,
        region: spec.region.clone(),
        extra: extra.into_iter().map(|(k, v)| (k.to_string(), v)).collect(),
    };
    let path = out_dir.join(episode_file_name(episode_id, &task.id, spec.seed));
    let mut writer = EpisodeWriter::create(&path, &meta)?;
    let reset =
        EpisodeControl::Reset { episode_id, task_id: task.id.clone(), seed: spec.seed, region: spec.region.clone() };
    put(&mut writer, &keys.episode(), 0, &reset)?;
    let mut recorder = EpisodeRecorder::new(keys, image_size);
    let mut observe = |tick: &Tick| recorder.observe(tick, &mut writer);
    let report = episode::run_with_operators(spec, config, operators, Some(&mut observe))?;
    anyhow::ensure!(
        report.success == outcome.success && report.reason == outcome.reason && report.stages == outcome.stages,
        "episode {} seed {} ran differently while recording ({} vs {}): the experts must be deterministic",
        task.id,
        spec.seed,
        report.reason,
        outcome.reason
    );
    let end_ns = step_ns(recorder.ticks);
    let result = EpisodeControl::Result {
        episode_id,
        success: report.success,
        reason: report.reason.clone(),
        stages: report.stages.clone(),
        duration_s: report.duration_s,
    };
    put(&mut writer, &keys.episode(), end_ns, &result)?;
    let file = writer.finish()?;
    Ok(CollectedEpisode { report, file, frames: recorder.rig.frames, wall_s: started.elapsed().as_secs_f64() })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn camera_clock_delivers_each_rate_per_simulated_second() {
        let mut clock = CameraClock::new();
        let mut counts = [0u64; 3];
        for step in 0..300 {
            for camera in clock.due(step) {
                counts[Camera::ALL.iter().position(|&c| c == camera).unwrap()] += 1;
            }
        }
        // Wrist, Body, Head over 3 s.
        assert_eq!(counts, [45, 180, 45]);
        let mut clock = CameraClock::new();
        assert_eq!(clock.due(0).len(), 3, "every camera at t = 0");
        assert!(clock.due(1).is_empty(), "the body camera's second frame is due at 16.7 ms");
        assert_eq!(clock.due(2), vec![Camera::Body]);
    }
}
