//! Image-caption data for pretraining the embedded CLIP: the scripted experts run in-process over tasks,
//! start regions and seeds, and every few world steps the tri-camera rig is rendered together with the
//! scene's [`caption`] and, for measuring only, its [`true_phase`].
//!
//! Episode `i` of a plan runs task `tasks[i % T]` from region `regions[(i / T) % R]` with seed
//! `first_seed + i`, so a plan is deterministic and two plans with disjoint seed ranges share no episode.

use falcon_common::config::FalconConfig;
use falcon_common::msg::Camera;

use crate::caption::caption;
use crate::episode::{self, EpisodeReport, Tick};
use crate::phase_truth::{check_phases, true_phase};
use crate::scene::WorldScene;
use crate::sim::EpisodeSpec;
use crate::task::TaskDef;

/// One scene: the three camera views at one instant, its caption and true phase.
#[derive(Debug, Clone)]
pub struct ClipSample {
    pub task: String,
    pub region: String,
    pub seed: u64,
    /// World step the views were taken at.
    pub step: u64,
    /// RGB8 `[side, side, 3]` renders in [`Camera::ALL`] order (wrist, body, head).
    pub views: [Vec<u8>; 3],
    pub side: u32,
    pub caption: String,
    /// Index into the task's `phases` (ground truth: for measuring, never for training).
    pub phase: usize,
}

#[derive(Debug, Clone)]
pub struct ClipDataSpec {
    pub tasks: Vec<String>,
    pub regions: Vec<String>,
    pub episodes: u64,
    pub first_seed: u64,
    /// A sample every this many world steps (10 ms each).
    pub every_steps: u64,
    /// Camera image side, pixels.
    pub image_size: u32,
}

impl ClipDataSpec {
    /// Both shipped tasks from every start region.
    pub fn shipped(episodes: u64, first_seed: u64, every_steps: u64, image_size: u32) -> Self {
        Self {
            tasks: vec!["t1".into(), "t2".into()],
            regions: vec!["center".into(), "left".into(), "right".into()],
            episodes,
            first_seed,
            every_steps,
            image_size,
        }
    }

    /// The seeds the plan uses: `first_seed..first_seed + episodes`.
    pub fn seeds(&self) -> std::ops::Range<u64> {
        self.first_seed..self.first_seed + self.episodes
    }

    /// The episodes, in order (see the module doc).
    pub fn plan(&self) -> anyhow::Result<Vec<EpisodeSpec>> {
        anyhow::ensure!(!self.tasks.is_empty() && !self.regions.is_empty(), "clip data: no tasks or no regions");
        anyhow::ensure!(self.every_steps > 0, "clip data: every_steps must be positive");
        let tasks = self.tasks.iter().map(|t| TaskDef::load(t)).collect::<anyhow::Result<Vec<_>>>()?;
        for task in &tasks {
            let names: Vec<&str> = task.phases.iter().map(|p| p.name.as_str()).collect();
            check_phases(&names).map_err(|e| anyhow::anyhow!("task {}: {e}", task.id))?;
            for region in &self.regions {
                task.region(region)?;
            }
        }
        let (t, r) = (tasks.len() as u64, self.regions.len() as u64);
        Ok((0..self.episodes)
            .map(|i| EpisodeSpec {
                task: tasks[(i % t) as usize].clone(),
                region: self.regions[((i / t) % r) as usize].clone(),
                seed: self.first_seed + i,
            })
            .collect())
    }
}

/// What a collection produced.
#[derive(Debug, Clone)]
pub struct ClipData {
    pub samples: Vec<ClipSample>,
    pub episodes: Vec<EpisodeReport>,
}

/// One episode's samples (and its report).
pub fn episode_samples(
    spec: &EpisodeSpec,
    config: &FalconConfig,
    every_steps: u64,
    side: u32,
) -> anyhow::Result<(Vec<ClipSample>, EpisodeReport)> {
    let mut scene: Option<WorldScene> = None;
    let mut samples = Vec::new();
    let mut observe = |tick: &Tick| -> anyhow::Result<()> {
        let world = tick.world;
        if !world.steps.is_multiple_of(every_steps) {
            return Ok(());
        }
        let scene = scene.get_or_insert_with(|| WorldScene::new(world));
        scene.update(world);
        let views = Camera::ALL.map(|camera| scene.render(world, camera, side, 0, tick.stamp_ns).rgb8);
        samples.push(ClipSample {
            task: world.task.id.clone(),
            region: world.spec_region.clone(),
            seed: world.seed,
            step: world.steps,
            views,
            side,
            caption: caption(world),
            phase: true_phase(world)?,
        });
        Ok(())
    };
    let report = episode::run_experts_observed(spec, config, Some(&mut observe))?;
    Ok((samples, report))
}

/// Runs the plan's episodes (progress bar when `progress`) and gathers their samples in plan order.
pub fn collect_clip_data(spec: &ClipDataSpec, config: &FalconConfig, progress: bool) -> anyhow::Result<ClipData> {
    let plan = spec.plan()?;
    let bar = if progress {
        crate::collect::progress_bar(plan.len() as u64, "clip data")
    } else {
        indicatif::ProgressBar::hidden()
    };
    let mut data = ClipData { samples: Vec::new(), episodes: Vec::new() };
    for episode in &plan {
        let (samples, report) = episode_samples(episode, config, spec.every_steps, spec.image_size)?;
        data.samples.extend(samples);
        data.episodes.push(report);
        bar.set_message(format!("{} samples", data.samples.len()));
        bar.inc(1);
    }
    bar.finish_and_clear();
    Ok(data)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plan_cycles_tasks_then_regions_with_consecutive_seeds() {
        let spec = ClipDataSpec::shipped(7, 100, 50, 16);
        let plan = spec.plan().unwrap();
        let got: Vec<(String, String, u64)> =
            plan.iter().map(|e| (e.task.id.clone(), e.region.clone(), e.seed)).collect();
        assert_eq!(got[0], ("t1".into(), "center".into(), 100));
        assert_eq!(got[1], ("t2".into(), "center".into(), 101));
        assert_eq!(got[2], ("t1".into(), "left".into(), 102));
        assert_eq!(got[5], ("t2".into(), "right".into(), 105));
        assert_eq!(got[6], ("t1".into(), "center".into(), 106));
        assert_eq!(spec.seeds(), 100..107);
        let mut bad = spec.clone();
        bad.regions = vec!["moon".into()];
        assert!(bad.plan().is_err());
    }

    #[test]
    fn a_short_episode_gives_deterministic_samples() {
        let mut task = TaskDef::load("t2").unwrap();
        task.time_limit_s = 1.0;
        let spec = EpisodeSpec { task, region: "center".into(), seed: 9 };
        let config = FalconConfig::default();
        let (a, report) = episode_samples(&spec, &config, 25, 16).unwrap();
        // The time limit ends the episode after its 100th step, so the scene at step 100 is taken too.
        assert_eq!(a.len(), 5, "steps 0, 25, 50, 75, 100 of a 1 s episode ({:?})", report.reason);
        assert!(a.iter().all(|s| s.views.iter().all(|v| v.len() == 16 * 16 * 3)));
        assert!(a[0].caption.contains("toy in the gripper"), "{}", a[0].caption);
        assert_eq!(a[0].phase, 0);
        let (b, _) = episode_samples(&spec, &config, 25, 16).unwrap();
        for (x, y) in a.iter().zip(&b) {
            assert_eq!((&x.views, &x.caption, x.phase, x.step), (&y.views, &y.caption, y.phase, y.step));
        }
        // The views are not blank.
        assert!(a[0].views.iter().all(|v| v.iter().any(|&p| p != v[0])));
    }
}
