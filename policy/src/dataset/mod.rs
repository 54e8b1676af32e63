//! Training data from recorded episodes (MCAP files of `falcon record` or `falcon collect`).
//!
//! [`Dataset::load`] reads every `.mcap` file of the given directories (and the files given), aligns the side's
//! streams at the policy rate ([`align`]), turns the messages into the side's spaces ([`spaces`]), splits the
//! episodes into training and validation sets, fits the [`Normalizers`] on the training split and builds the
//! samples of Chi et al.: an observation window of `obs_horizon` ticks ending at `t` and an action chunk of
//! `pred_horizon` ticks starting at `t - obs_horizon + 1`, padded at the edges of the episode by repeating its
//! first / last tick. [`Dataset::batch`] produces the flat, normalised arrays the model wraps into tensors.
//!
//! Files that are corrupt, truncated (a crashed recorder), undecodable or lack a stream are listed by name
//! with the reason in the [`LoadReport`] and skipped, never partly used.

pub mod align;
pub mod augment;
mod batch;
pub mod episode;
pub mod lerobot;
pub mod normalize;
pub mod spaces;

use std::fmt;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::Context;
use falcon_record::EpisodeReader;
use rand::seq::SliceRandom;
use rand::SeedableRng;
use serde::{Deserialize, Serialize};

pub use batch::Batch;
pub use episode::{EpisodeData, StreamSkew, LATENT_TOPIC};
pub use normalize::{Normalizer, Normalizers};
pub use spaces::Side;

/// How episodes become samples. Saved with a checkpoint (the horizons and crop must match at inference).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct DatasetConfig {
    /// Policy rate: ticks per second of log time.
    pub rate_hz: f64,
    /// Observation window `T_obs`.
    pub obs_horizon: usize,
    /// Action chunk `T_pred`.
    pub pred_horizon: usize,
    /// A tick is dropped (ending a run) when a stream's latest message is older than this, seconds.
    pub max_skew_s: f64,
    /// Use `z_t` (the `latent` topic) where recorded.
    pub use_latent: bool,
    /// Expected square image side; None: taken from the first loaded episode.
    pub image_size: Option<u32>,
    /// Crop side, random in training and centred at evaluation (Chi et al. crop 84 of 96); None: the whole
    /// image, no crop. The shipped policies use no crop: in the simulator's 64 px views the cue for heading
    /// and lateral offset at 2 m is one or two pixels, which a random shift of several pixels would wash out.
    pub crop: Option<u32>,
    /// Fraction of episodes held out for validation.
    pub val_fraction: f64,
    /// Seed of the train/validation split.
    pub split_seed: u64,
    /// How the features of LeRobotDataset folders among the data map onto the sides; None: the layout
    /// `falcon export lerobot` writes.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub lerobot_mapping: Option<lerobot::LeRobotMapping>,
}

impl Default for DatasetConfig {
    fn default() -> Self {
        Self {
            rate_hz: 10.0,
            obs_horizon: 2,
            pred_horizon: 16,
            max_skew_s: 0.1,
            use_latent: false,
            image_size: None,
            crop: None,
            val_fraction: 0.1,
            split_seed: 0,
            lerobot_mapping: None,
        }
    }
}

impl DatasetConfig {
    fn validate(&self) -> anyhow::Result<()> {
        anyhow::ensure!(self.rate_hz.is_finite() && self.rate_hz > 0.0, "rate_hz must be positive");
        anyhow::ensure!(self.obs_horizon >= 1, "obs_horizon must be at least 1");
        anyhow::ensure!(self.pred_horizon >= self.obs_horizon, "pred_horizon must be at least obs_horizon");
        anyhow::ensure!(self.max_skew_s.is_finite() && self.max_skew_s >= 0.0, "max_skew_s must be non-negative");
        anyhow::ensure!((0.0..1.0).contains(&self.val_fraction), "val_fraction must be in [0, 1)");
        Ok(())
    }

    /// The crop side used for images of `image_side` pixels.
    pub fn crop_side(&self, image_side: usize) -> usize {
        self.crop.map_or(image_side, |c| c as usize).clamp(1, image_side.max(1))
    }
}

/// A file that was not used, and why.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SkippedFile {
    pub path: PathBuf,
    pub reason: String,
}

/// A file that was used.
#[derive(Debug, Clone)]
pub struct LoadedEpisode {
    pub path: PathBuf,
    pub ticks: usize,
    pub samples: usize,
    pub runs: usize,
    pub stale_ticks: usize,
    pub duration_s: f64,
    pub latent: bool,
    pub skew: Vec<StreamSkew>,
}

/// What [`Dataset::load`] did with each file.
#[derive(Debug, Clone, Default)]
pub struct LoadReport {
    pub loaded: Vec<LoadedEpisode>,
    pub skipped: Vec<SkippedFile>,
    pub load_s: f64,
}

impl fmt::Display for LoadReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let samples: usize = self.loaded.iter().map(|e| e.samples).sum();
        writeln!(
            f,
            "{} episodes loaded ({samples} samples), {} skipped, in {:.2} s",
            self.loaded.len(),
            self.skipped.len(),
            self.load_s
        )?;
        for e in &self.loaded {
            let worst = e.skew.iter().max_by_key(|s| s.max_ns);
            writeln!(
                f,
                "  {}: {} ticks over {:.1} s, {} samples, {} runs, {} stale ticks{}{}",
                e.path.display(),
                e.ticks,
                e.duration_s,
                e.samples,
                e.runs,
                e.stale_ticks,
                worst.map_or(String::new(), |s| format!(", max skew {:.1} ms ({})", s.max_ns as f64 * 1e-6, s.topic)),
                if e.latent { ", with z_t" } else { "" }
            )?;
        }
        for s in &self.skipped {
            writeln!(f, "  skipped {}: {}", s.path.display(), s.reason)?;
        }
        Ok(())
    }
}

/// Episodes of the training and validation sets (indices into [`Dataset::episodes`]); disjoint.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Split {
    pub train: Vec<usize>,
    pub val: Vec<usize>,
}

/// Shuffles `0..episodes` with `seed` and holds out `round(fraction * episodes)` of them (at least one when
/// `fraction > 0` and there are two or more episodes, never all of them).
pub fn split_episodes(episodes: usize, fraction: f64, seed: u64) -> Split {
    let mut order: Vec<usize> = (0..episodes).collect();
    order.shuffle(&mut rand::rngs::StdRng::seed_from_u64(seed));
    let mut n_val = (fraction * episodes as f64).round() as usize;
    if fraction > 0.0 && episodes >= 2 {
        n_val = n_val.clamp(1, episodes - 1);
    }
    n_val = n_val.min(episodes.saturating_sub(1));
    let mut val = order[..n_val].to_vec();
    let mut train = order[n_val..].to_vec();
    val.sort_unstable();
    train.sort_unstable();
    Split { train, val }
}

/// One sample: the window ending at tick `end` of episode `episode`, inside the run `run`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SampleRef {
    pub episode: usize,
    pub end: usize,
    pub run: std::ops::Range<usize>,
}

/// Aligned episodes of one side, their samples, split and normalisation statistics.
#[derive(Debug, Clone)]
pub struct Dataset {
    pub side: Side,
    pub config: DatasetConfig,
    episodes: Vec<EpisodeData>,
    samples: Vec<SampleRef>,
    split: Split,
    stats: Normalizers,
    image_side: usize,
    latent_dim: Option<usize>,
}

/// The `.mcap` files of `paths`: directories are listed (sorted, not recursively), files taken as given.
pub fn episode_files(paths: &[PathBuf]) -> anyhow::Result<Vec<PathBuf>> {
    let mut files = Vec::new();
    for path in paths {
        let meta = std::fs::metadata(path).with_context(|| format!("reading {}", path.display()))?;
        if meta.is_dir() {
            let mut found: Vec<PathBuf> = std::fs::read_dir(path)
                .with_context(|| format!("listing {}", path.display()))?
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| p.is_file() && p.extension().is_some_and(|x| x == "mcap"))
                .collect();
            found.sort();
            files.extend(found);
        } else {
            files.push(path.clone());
        }
    }
    Ok(files)
}

/// Episodes accepted so far while loading, and the image side and z_t width they fixed.
struct Loading {
    report: LoadReport,
    episodes: Vec<EpisodeData>,
    image_side: Option<usize>,
    latent_dim: Option<usize>,
}

impl Loading {
    /// Takes a built episode, or lists it as skipped with the reason.
    fn accept(&mut self, path: PathBuf, built: Result<EpisodeData, String>) {
        let reason = match built {
            Ok(data) => match (data.latent.is_some(), self.latent_dim) {
                (true, Some(l)) if l != data.latent_dim => {
                    format!("z_t has {} values, other episodes {l}", data.latent_dim)
                }
                (has_latent, _) => {
                    if has_latent {
                        self.latent_dim = Some(data.latent_dim);
                    }
                    self.image_side = Some(data.image_side);
                    self.episodes.push(data);
                    return;
                }
            },
            Err(reason) => reason,
        };
        tracing::warn!(file = %path.display(), %reason, "skipping episode");
        self.report.skipped.push(SkippedFile { path, reason });
    }
}

impl Dataset {
    /// Loads every episode of `paths` for `side`: MCAP recordings (files, or folders of them) and LeRobotDataset
    /// folders (mapped by `config.lerobot_mapping`). Fails only when the paths cannot be listed, the config is
    /// invalid, a mapping does not fit its dataset or no episode is usable; skipped episodes are named in the
    /// report.
    pub fn load(paths: &[PathBuf], side: Side, config: &DatasetConfig) -> anyhow::Result<(Dataset, LoadReport)> {
        config.validate()?;
        let started = Instant::now();
        let mut loading = Loading {
            report: LoadReport::default(),
            episodes: Vec::new(),
            image_side: config.image_size.map(|s| s as usize),
            latent_dim: None,
        };
        let default_mapping = lerobot::LeRobotMapping::falcon();
        let mapping = config.lerobot_mapping.as_ref().unwrap_or(&default_mapping);
        for source in paths {
            if falcon_lerobot::is_lerobot_dataset(source) {
                for (path, built) in lerobot::side_episodes(source, side, config, mapping, loading.image_side)? {
                    loading.accept(path, built);
                }
                continue;
            }
            for path in episode_files(std::slice::from_ref(source))? {
                let built = match EpisodeReader::open(&path) {
                    // The reader's message starts with the path, which the report already shows.
                    Err(e) => {
                        let text = e.to_string();
                        let prefix = format!("{}: ", path.display());
                        Err(text.strip_prefix(&prefix).unwrap_or(&text).to_string())
                    }
                    Ok(episode) => episode::build(&episode, side, config, loading.image_side),
                };
                loading.accept(path, built);
            }
        }
        let Loading { mut report, episodes, image_side, latent_dim } = loading;
        if episodes.is_empty() {
            anyhow::bail!("no usable episode in {paths:?}\n{report}");
        }
        let image_side = image_side.expect("an episode was loaded");
        let crop = config.crop_side(image_side);
        anyhow::ensure!(crop <= image_side, "crop {crop} px is larger than the {image_side} px images");

        let mut samples = Vec::new();
        for (e, data) in episodes.iter().enumerate() {
            let before = samples.len();
            for run in &data.runs {
                samples.extend(run.clone().map(|end| SampleRef { episode: e, end, run: run.clone() }));
            }
            report.loaded.push(LoadedEpisode {
                path: data.path.clone(),
                ticks: data.ticks(),
                samples: samples.len() - before,
                runs: data.runs.len(),
                stale_ticks: data.stale_ticks,
                duration_s: data.duration_s(),
                latent: data.latent.is_some(),
                skew: data.skew.clone(),
            });
        }
        let split = split_episodes(episodes.len(), config.val_fraction, config.split_seed);
        let stats = fit_stats(side, &episodes, &split.train);
        report.load_s = started.elapsed().as_secs_f64();
        let dataset = Dataset { side, config: config.clone(), episodes, samples, split, stats, image_side, latent_dim };
        Ok((dataset, report))
    }

    pub fn episodes(&self) -> &[EpisodeData] {
        &self.episodes
    }

    /// Number of samples (every valid tick of every episode is a window end).
    pub fn len(&self) -> usize {
        self.samples.len()
    }

    pub fn is_empty(&self) -> bool {
        self.samples.is_empty()
    }

    pub fn samples(&self) -> &[SampleRef] {
        &self.samples
    }

    pub fn split(&self) -> &Split {
        &self.split
    }

    fn indices_of(&self, episodes: &[usize]) -> Vec<usize> {
        (0..self.samples.len()).filter(|&i| episodes.contains(&self.samples[i].episode)).collect()
    }

    /// Sample indices of the training episodes.
    pub fn train_indices(&self) -> Vec<usize> {
        self.indices_of(&self.split.train)
    }

    /// Sample indices of the validation episodes.
    pub fn val_indices(&self) -> Vec<usize> {
        self.indices_of(&self.split.val)
    }

    /// Normalisation statistics (fitted on the training split at load); save them in the checkpoint.
    pub fn stats(&self) -> &Normalizers {
        &self.stats
    }

    /// Replaces the statistics (e.g. those of a checkpoint being fine-tuned).
    pub fn set_stats(&mut self, stats: Normalizers) -> anyhow::Result<()> {
        anyhow::ensure!(stats.side == self.side, "statistics of the {} side", stats.side.name());
        anyhow::ensure!(
            stats.proprio.dim() == self.side.proprio_dim() && stats.action.dim() == self.side.action_dim(),
            "statistics of the wrong dimensions"
        );
        self.stats = stats;
        Ok(())
    }

    pub fn image_side(&self) -> usize {
        self.image_side
    }

    /// Side of the images in a batch.
    pub fn crop_side(&self) -> usize {
        self.config.crop_side(self.image_side)
    }

    /// Width of `z_t` when the latent was requested and at least one episode recorded it.
    pub fn latent_dim(&self) -> Option<usize> {
        self.latent_dim
    }

    /// Ticks of sample `i` (within its episode): the observation window and the action chunk, edge-padded.
    pub fn sample_ticks(&self, i: usize) -> (Vec<usize>, Vec<usize>) {
        let s = &self.samples[i];
        let (to, tp) = (self.config.obs_horizon as isize, self.config.pred_horizon as isize);
        let (lo, hi) = (s.run.start as isize, s.run.end as isize - 1);
        let start = s.end as isize - to + 1;
        let obs = (start..=s.end as isize).map(|k| k.clamp(lo, hi) as usize).collect();
        let act = (start..start + tp).map(|k| k.clamp(lo, hi) as usize).collect();
        (obs, act)
    }
}

/// Min-max statistics of proprio and action over every tick of the `train` episodes.
pub fn fit_stats(side: Side, episodes: &[EpisodeData], train: &[usize]) -> Normalizers {
    let chosen = || train.iter().map(|&e| &episodes[e]);
    let proprio = Normalizer::fit(
        side.proprio_dim(),
        chosen().flat_map(|e| (0..e.ticks()).map(move |k| e.proprio_at(k))).collect::<Vec<_>>(),
    );
    let action = Normalizer::fit(
        side.action_dim(),
        chosen().flat_map(|e| (0..e.ticks()).map(move |k| e.action_at(k))).collect::<Vec<_>>(),
    );
    Normalizers { side, proprio, action }
}

/// Convenience for tools: loads with the default config.
pub fn load_default(dir: &Path, side: Side) -> anyhow::Result<(Dataset, LoadReport)> {
    Dataset::load(&[dir.to_path_buf()], side, &DatasetConfig::default())
}

#[cfg(test)]
mod tests;
