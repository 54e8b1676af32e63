//! The policies' datasets as LeRobotDatasets (v3.0), both ways.
//!
//! Export ([`export`]): each recorded episode is aligned for both sides on the policy-rate grid, as training
//! aligns it, and every tick valid for both becomes one LeRobot frame: `observation.images.{wrist,body,head}`,
//! `observation.state` = arm proprio (10) then base proprio (8), `action` = arm action (10) then base action
//! (5), element names `arm.x` ... `base.height` ([`LeRobotMapping::falcon`] documents them). A stretch of
//! ticks broken by a stale one starts a new LeRobot episode, so every LeRobot episode runs at exactly `fps`.
//!
//! Import ([`side_episodes`]): a mapping names, per side, the image feature of each of its cameras and the
//! elements (by name or index) of the state and action features that make its proprio and action spaces. The
//! frames then go through the same alignment as a recording, so a dataset exported and imported again gives
//! the same samples. Images that are not square are centre-cropped; other sizes are resized (bilinear).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{bail, ensure, Context};
use falcon_common::msg::Camera;
use falcon_lerobot::{DatasetSpec, DatasetWriter, Episode, LeRobotDataset, RgbImage, WriteSummary};
use falcon_record::{EpisodeMeta, EpisodeReader};
use serde::{Deserialize, Serialize};

use super::augment::to_square_rgb8;
use super::episode::{self, assemble, EpisodeData, SideStreams};
use super::spaces::Side;
use super::{episode_files, DatasetConfig, SkippedFile};

pub const STATE_FEATURE: &str = "observation.state";
pub const ACTION_FEATURE: &str = "action";
/// The cameras as exported, in this order.
pub const CAMERAS: [Camera; 3] = [Camera::Wrist, Camera::Body, Camera::Head];

pub fn image_feature(camera: Camera) -> String {
    format!("observation.images.{}", camera.name())
}

/// Elements of one flat feature, by name (its `names` in info.json) or by index.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Selection {
    pub feature: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub names: Option<Vec<String>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub indices: Option<Vec<usize>>,
}

/// Where one side's cameras, proprio and action come from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SideMapping {
    /// Camera name (`wrist`, `body`, `head`) to image feature.
    pub cameras: BTreeMap<String, String>,
    pub state: Selection,
    pub action: Selection,
}

/// How a LeRobotDataset's features become both sides' spaces (a TOML file with `[arm]` and `[base]` tables;
/// docs/datasets.md shows one).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LeRobotMapping {
    pub arm: SideMapping,
    pub base: SideMapping,
}

fn prefixed(side: Side, names: &[&str]) -> Vec<String> {
    names.iter().map(|n| format!("{}.{n}", side.name())).collect()
}

impl LeRobotMapping {
    /// The layout [`export`] writes.
    pub fn falcon() -> Self {
        let side = |side: Side| SideMapping {
            cameras: side.cameras().iter().map(|c| (c.name().to_string(), image_feature(*c))).collect(),
            state: Selection {
                feature: STATE_FEATURE.into(),
                names: Some(prefixed(side, side.proprio_names())),
                indices: None,
            },
            action: Selection {
                feature: ACTION_FEATURE.into(),
                names: Some(prefixed(side, side.action_names())),
                indices: None,
            },
        };
        Self { arm: side(Side::Arm), base: side(Side::Base) }
    }

    pub fn load(path: &Path) -> anyhow::Result<Self> {
        let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
        toml::from_str(&text).with_context(|| format!("{}: not a LeRobot feature mapping", path.display()))
    }

    pub fn side(&self, side: Side) -> &SideMapping {
        match side {
            Side::Arm => &self.arm,
            Side::Base => &self.base,
        }
    }
}

/// A side's mapping checked against a dataset: feature names and element indices.
struct Resolved {
    cameras: Vec<String>,
    state: (String, Vec<usize>),
    action: (String, Vec<usize>),
}

fn resolve_selection(
    ds: &LeRobotDataset,
    sel: &Selection,
    field: &str,
    expected: &[&str],
) -> anyhow::Result<(String, Vec<usize>)> {
    let feature = ds.info.features.get(&sel.feature).with_context(|| {
        format!("{field}.feature: the dataset has no feature `{}` (it has: {})", sel.feature, feature_list(ds))
    })?;
    ensure!(!feature.is_visual(), "{field}.feature: `{}` is an image, not a vector", sel.feature);
    let indices = match (&sel.names, &sel.indices) {
        (Some(_), Some(_)) => bail!("{field}: give names or indices, not both"),
        (Some(names), None) => {
            let known = feature.element_names().with_context(|| {
                format!("{field}.names: feature `{}` has no element names; select by indices", sel.feature)
            })?;
            names
                .iter()
                .map(|n| {
                    known.iter().position(|k| k == n).with_context(|| {
                        format!("{field}.names: `{n}` is not an element of `{}` ({})", sel.feature, known.join(", "))
                    })
                })
                .collect::<anyhow::Result<Vec<_>>>()?
        }
        (None, Some(indices)) => {
            if let Some(&bad) = indices.iter().find(|&&i| i >= feature.len()) {
                bail!("{field}.indices: {bad} is out of range for `{}` of {} values", sel.feature, feature.len());
            }
            indices.clone()
        }
        (None, None) if feature.len() == expected.len() => (0..feature.len()).collect(),
        (None, None) => bail!(
            "{field}: `{}` has {} values and the side needs {}; give names or indices",
            sel.feature,
            feature.len(),
            expected.len()
        ),
    };
    ensure!(
        indices.len() == expected.len(),
        "{field} selects {} values; the side needs {} ({})",
        indices.len(),
        expected.len(),
        expected.join(", ")
    );
    Ok((sel.feature.clone(), indices))
}

fn feature_list(ds: &LeRobotDataset) -> String {
    ds.info.features.keys().cloned().collect::<Vec<_>>().join(", ")
}

fn resolve(ds: &LeRobotDataset, side: Side, mapping: &SideMapping) -> anyhow::Result<Resolved> {
    let name = side.name();
    let mut cameras = Vec::new();
    for camera in side.cameras() {
        let field = format!("{name}.cameras.{}", camera.name());
        let feature = mapping.cameras.get(camera.name()).with_context(|| format!("{field} is not mapped"))?;
        let f = ds.info.features.get(feature).with_context(|| {
            format!("{field}: the dataset has no feature `{feature}` (it has: {})", feature_list(ds))
        })?;
        ensure!(f.is_visual(), "{field}: `{feature}` is {} data, not an image", f.dtype);
        cameras.push(feature.clone());
    }
    if let Some(extra) = mapping.cameras.keys().find(|c| !side.cameras().iter().any(|k| k.name() == c.as_str())) {
        bail!("{name}.cameras.{extra}: the {name} side has no such camera");
    }
    let state = resolve_selection(ds, &mapping.state, &format!("{name}.state"), side.proprio_names())?;
    let action = resolve_selection(ds, &mapping.action, &format!("{name}.action"), side.action_names())?;
    Ok(Resolved { cameras, state, action })
}

/// Log time of each frame on the dataset's frame grid (float32 timestamps snapped to `k / fps` when they are
/// within 1% of a frame of it).
fn frame_times_ns(timestamps: &[f32], fps: u32) -> Result<Vec<u64>, String> {
    let fps = f64::from(fps);
    let mut out = Vec::with_capacity(timestamps.len());
    for (i, &t) in timestamps.iter().enumerate() {
        let t = f64::from(t);
        if !t.is_finite() || t < 0.0 {
            return Err(format!("frame {i} has timestamp {t}"));
        }
        let k = (t * fps).round();
        let ns = if (t * fps - k).abs() < 0.01 { (k * 1e9 / fps).round() } else { (t * 1e9).round() };
        let ns = ns as u64;
        if out.last().is_some_and(|&last| ns <= last) {
            return Err(format!("timestamps do not increase at frame {i} ({t} s)"));
        }
        out.push(ns);
    }
    Ok(out)
}

fn square(image: &RgbImage, side: usize) -> Vec<u8> {
    to_square_rgb8(&image.rgb, image.width as usize, image.height as usize, side)
}

/// `root`'s episodes for `side`, each aligned like a recording (`Err`: why that episode is skipped). Fails
/// as a whole when the mapping does not fit the dataset (the message names the mapping's field).
pub(crate) fn side_episodes(
    root: &Path,
    side: Side,
    config: &DatasetConfig,
    mapping: &LeRobotMapping,
    image_side: Option<usize>,
) -> anyhow::Result<Vec<(PathBuf, Result<EpisodeData, String>)>> {
    let ds = LeRobotDataset::open(root)?;
    let r = resolve(&ds, side, mapping.side(side))
        .with_context(|| format!("{}: the LeRobot feature mapping does not fit", root.display()))?;
    let mut features: Vec<&str> = r.cameras.iter().map(String::as_str).collect();
    for f in [&r.state.0, &r.action.0] {
        if !features.contains(&f.as_str()) {
            features.push(f);
        }
    }
    let episodes = ds.read_episodes(&features)?;
    let mut out = Vec::with_capacity(episodes.len());
    let mut side_px = image_side;
    for (i, ep) in episodes.into_iter().enumerate() {
        let path = root.join(format!("episode-{i:06}"));
        let meta = EpisodeMeta {
            episode_id: i as u64,
            task_id: ep.task.clone(),
            seed: 0,
            region: String::new(),
            extra: BTreeMap::from([("source".to_string(), "lerobot".to_string())]),
        };
        let built = frame_times_ns(&ep.timestamps, ds.info.fps).and_then(|times| {
            let first = &ep.images[&r.cameras[0]];
            let px = *side_px.get_or_insert_with(|| first.first().map_or(1, |im| im.width.min(im.height) as usize));
            let cameras = r
                .cameras
                .iter()
                .map(|f| (times.clone(), ep.images[f].iter().map(|im| square(im, px)).collect()))
                .collect();
            let pick = |(feature, idx): &(String, Vec<usize>)| -> Vec<Vec<f32>> {
                (0..ep.frames())
                    .map(|k| {
                        let row = ep.vector_at(feature, k).expect("read");
                        idx.iter().map(|&i| row[i]).collect()
                    })
                    .collect()
            };
            let streams = SideStreams {
                image_side: px,
                cameras,
                proprio: (times.clone(), pick(&r.state)),
                action: (times.clone(), pick(&r.action)),
                latent: None,
            };
            assemble(path.clone(), meta, side, config, streams)
        });
        out.push((path, built));
    }
    Ok(out)
}

/// How [`export`] aligns the recordings.
#[derive(Debug, Clone)]
pub struct ExportOptions {
    /// The dataset config whose rate, skew budget and image size the recordings are aligned with.
    pub dataset: DatasetConfig,
    pub robot_type: String,
    /// Task instruction by task id (`t1` -> "Open the drawer ..."); an unknown id is written as is.
    pub instructions: BTreeMap<String, String>,
}

/// What [`export`] did with each recording.
#[derive(Debug, Clone)]
pub struct ExportReport {
    pub summary: WriteSummary,
    /// Recording, LeRobot episodes made from it, frames.
    pub exported: Vec<(PathBuf, usize, usize)>,
    pub skipped: Vec<SkippedFile>,
}

/// Both sides of one recording on their common ticks, split where a tick is missing.
fn paired_runs(arm: &EpisodeData, base: &EpisodeData, period_ns: u64) -> Vec<Vec<(usize, usize)>> {
    let base_at: BTreeMap<u64, usize> = base.tick_ns.iter().enumerate().map(|(k, &t)| (t, k)).collect();
    let mut runs: Vec<Vec<(usize, usize)>> = Vec::new();
    let mut last: Option<u64> = None;
    for (ka, t) in arm.tick_ns.iter().enumerate() {
        let Some(&kb) = base_at.get(t) else { continue };
        if last.is_none_or(|l| t - l != period_ns) {
            runs.push(Vec::new());
        }
        runs.last_mut().expect("pushed").push((ka, kb));
        last = Some(*t);
    }
    runs
}

fn lerobot_episode(arm: &EpisodeData, base: &EpisodeData, run: &[(usize, usize)], task: &str) -> Episode {
    let t0 = arm.tick_ns[run[0].0];
    let side = arm.image_side as u32;
    let mut ep = Episode { task: task.to_string(), ..Episode::default() };
    let (mut state, mut action) = (Vec::new(), Vec::new());
    let mut images: [Vec<RgbImage>; 3] = Default::default();
    for &(ka, kb) in run {
        ep.timestamps.push(((arm.tick_ns[ka] - t0) as f64 * 1e-9) as f32);
        state.extend_from_slice(arm.proprio_at(ka));
        state.extend_from_slice(base.proprio_at(kb));
        action.extend_from_slice(arm.action_at(ka));
        action.extend_from_slice(base.action_at(kb));
        let frames = [&arm.images[0][ka], &arm.images[1][ka], &base.images[0][kb]];
        for (out, rgb) in images.iter_mut().zip(frames) {
            out.push(RgbImage { width: side, height: side, rgb: rgb.clone() });
        }
    }
    ep.vectors.insert(STATE_FEATURE.into(), state);
    ep.vectors.insert(ACTION_FEATURE.into(), action);
    for (camera, frames) in CAMERAS.iter().zip(images) {
        ep.images.insert(image_feature(*camera), frames);
    }
    ep
}

fn spec(fps: u32, robot_type: &str, image_side: u32) -> DatasetSpec {
    let names = |f: fn(Side) -> &'static [&'static str]| -> Vec<String> {
        [Side::Arm, Side::Base].iter().flat_map(|&s| prefixed(s, f(s))).collect()
    };
    DatasetSpec {
        fps,
        robot_type: Some(robot_type.to_string()),
        vectors: vec![
            (STATE_FEATURE.into(), names(Side::proprio_names)),
            (ACTION_FEATURE.into(), names(Side::action_names)),
        ],
        images: CAMERAS.iter().map(|c| (image_feature(*c), image_side, image_side)).collect(),
        data_files_size_in_mb: falcon_lerobot::info::DEFAULT_DATA_FILE_SIZE_IN_MB,
    }
}

/// Writes the recordings of `paths` (MCAP files or folders of them) as a LeRobotDataset in `out`.
pub fn export(
    paths: &[PathBuf],
    out: &Path,
    options: &ExportOptions,
    progress: Option<&indicatif::ProgressBar>,
) -> anyhow::Result<ExportReport> {
    let config = &options.dataset;
    let rate = config.rate_hz;
    ensure!(
        (rate - rate.round()).abs() < 1e-9 && rate >= 1.0,
        "LeRobot frame rates are whole numbers; the dataset rate is {rate} Hz"
    );
    let period_ns = (1e9 / rate).round() as u64;
    let files = episode_files(paths)?;
    ensure!(!files.is_empty(), "no .mcap recording in {paths:?}");
    if let Some(p) = progress {
        p.set_length(files.len() as u64);
    }
    let mut writer: Option<DatasetWriter> = None;
    let mut image_side = config.image_size.map(|s| s as usize);
    let (mut exported, mut skipped) = (Vec::new(), Vec::new());
    for path in files {
        if let Some(p) = progress {
            p.inc(1);
        }
        let mut skip = |reason: String| {
            tracing::warn!(file = %path.display(), %reason, "not exported");
            skipped.push(SkippedFile { path: path.clone(), reason });
        };
        let recording = match EpisodeReader::open(&path) {
            Ok(r) => r,
            Err(e) => {
                skip(e.to_string());
                continue;
            }
        };
        let both = episode::build(&recording, Side::Arm, config, image_side)
            .and_then(|arm| episode::build(&recording, Side::Base, config, Some(arm.image_side)).map(|b| (arm, b)));
        let (arm, base) = match both {
            Ok(b) => b,
            Err(reason) => {
                skip(reason);
                continue;
            }
        };
        image_side = Some(arm.image_side);
        let runs = paired_runs(&arm, &base, period_ns);
        if runs.is_empty() {
            skip("no tick is valid for both sides".into());
            continue;
        }
        let task = options.instructions.get(&arm.meta.task_id).cloned().unwrap_or_else(|| arm.meta.task_id.clone());
        if writer.is_none() {
            writer = Some(DatasetWriter::create(out, spec(rate as u32, &options.robot_type, arm.image_side as u32))?);
        }
        let w = writer.as_mut().expect("created");
        let mut frames = 0;
        for run in &runs {
            w.write_episode(&lerobot_episode(&arm, &base, run, &task))
                .with_context(|| format!("exporting {}", path.display()))?;
            frames += run.len();
        }
        exported.push((path.clone(), runs.len(), frames));
    }
    let Some(writer) = writer else {
        bail!(
            "no recording could be exported: {}",
            skipped.iter().map(|s| format!("{}: {}", s.path.display(), s.reason)).collect::<Vec<_>>().join("; ")
        );
    };
    Ok(ExportReport { summary: writer.finish()?, exported, skipped })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn timestamps_snap_to_the_frame_grid() {
        let ts: Vec<f32> = (0..40).map(|k| k as f32 / 30.0).collect();
        let ns = frame_times_ns(&ts, 30).unwrap();
        assert!(ns.iter().enumerate().all(|(k, &t)| t == (k as f64 * 1e9 / 30.0).round() as u64));
        assert_eq!(frame_times_ns(&[0.0, 0.125], 10).unwrap()[1], 125_000_000);
        assert!(frame_times_ns(&[0.0, 0.1, 0.1], 10).unwrap_err().contains("frame 2"));
        assert!(frame_times_ns(&[f32::NAN], 10).is_err());
    }

    #[test]
    fn square_resize_crops_the_centre_and_keeps_same_size_images() {
        // 4x2: the centre 2x2 is columns 1..3.
        let rgb: Vec<u8> = (0..4 * 2).flat_map(|p| [p as u8 * 10, 0, 0]).collect();
        let im = RgbImage::new(4, 2, rgb).unwrap();
        let out = square(&im, 2);
        assert_eq!(out.chunks(3).map(|p| p[0]).collect::<Vec<_>>(), vec![10, 20, 50, 60]);
        // Halving averages 2x2 blocks of a flat image exactly.
        let flat = RgbImage::new(4, 4, vec![77; 48]).unwrap();
        assert!(square(&flat, 2).iter().all(|&v| v == 77));
    }

    #[test]
    fn the_default_mapping_reads_the_exported_layout() {
        let m = LeRobotMapping::falcon();
        assert_eq!(m.arm.cameras["wrist"], "observation.images.wrist");
        assert_eq!(m.base.cameras["head"], "observation.images.head");
        assert_eq!(m.arm.state.names.as_ref().unwrap()[0], "arm.x");
        assert_eq!(m.base.action.names.as_ref().unwrap().len(), 5);
        let text = toml::to_string(&m).unwrap();
        assert_eq!(toml::from_str::<LeRobotMapping>(&text).unwrap(), m);
        let s = spec(10, "falcon", 32);
        assert_eq!(s.vectors[0].1.len(), 18);
        assert_eq!(s.vectors[1].1.len(), 15);
        assert_eq!(&s.vectors[0].1[10], "base.vx");
    }
}
