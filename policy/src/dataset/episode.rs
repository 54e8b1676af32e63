//! One recorded episode aligned at the policy rate for one side: per tick the side's camera images, proprio,
//! action and (optionally) `z_t`.

use std::collections::HashMap;
use std::ops::Range;
use std::path::PathBuf;

use falcon_common::codec::{self, WireMessage};
use falcon_common::msg::{ArmState, ArmTarget, BaseCommand, BaseState, CameraFrame, Latent};
use falcon_record::{Episode, EpisodeMeta, RecordedMessage};
use serde::{Deserialize, Serialize};

use super::align::align;
use super::spaces::{self, Side};
use super::DatasetConfig;

/// Topic of the shared latent `z_t`.
pub const LATENT_TOPIC: &str = "latent";

/// How far the aligned messages of one stream lagged the ticks.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StreamSkew {
    /// Topic below `falcon/{robot}/`.
    pub topic: String,
    pub max_ns: u64,
    pub mean_ns: f64,
}

/// One episode aligned on the tick grid. Ticks are the valid (fresh) ones in time order; `runs` are the
/// contiguous stretches of them (a stale tick ends a run; samples never cross runs).
#[derive(Debug, Clone)]
pub struct EpisodeData {
    pub path: PathBuf,
    pub meta: EpisodeMeta,
    pub side: Side,
    /// Square image side in pixels.
    pub image_side: usize,
    /// Log time of each tick, ns.
    pub tick_ns: Vec<u64>,
    /// `images[c][k]`: RGB8 HWC bytes (`image_side^2 * 3`) of camera `side.cameras()[c]` at tick `k`.
    pub images: Vec<Vec<Vec<u8>>>,
    /// `[ticks, proprio_dim]` row-major.
    pub proprio: Vec<f32>,
    /// `[ticks, action_dim]` row-major.
    pub action: Vec<f32>,
    /// `[ticks, latent_dim]` row-major, when the latent was requested and recorded.
    pub latent: Option<Vec<f32>>,
    pub latent_dim: usize,
    pub runs: Vec<Range<usize>>,
    /// Grid ticks dropped because a stream's latest message was older than the skew budget.
    pub stale_ticks: usize,
    /// Per aligned stream (cameras, proprio, action, latent), over the valid ticks.
    pub skew: Vec<StreamSkew>,
}

impl EpisodeData {
    pub fn ticks(&self) -> usize {
        self.tick_ns.len()
    }

    pub fn proprio_at(&self, tick: usize) -> &[f32] {
        let p = self.side.proprio_dim();
        &self.proprio[tick * p..(tick + 1) * p]
    }

    pub fn action_at(&self, tick: usize) -> &[f32] {
        let a = self.side.action_dim();
        &self.action[tick * a..(tick + 1) * a]
    }

    pub fn latent_at(&self, tick: usize) -> Option<&[f32]> {
        let l = self.latent_dim;
        self.latent.as_ref().map(|z| &z[tick * l..(tick + 1) * l])
    }

    /// Seconds from the first to the last tick.
    pub fn duration_s(&self) -> f64 {
        match (self.tick_ns.first(), self.tick_ns.last()) {
            (Some(a), Some(b)) => (b - a) as f64 * 1e-9,
            _ => 0.0,
        }
    }
}

/// `falcon/{robot}/{topic}` -> `{topic}`.
fn relative_topic(key: &str) -> Option<&str> {
    key.strip_prefix("falcon/")?.split_once('/').map(|(_, rest)| rest)
}

fn messages_of<'a>(map: &'a HashMap<&str, Vec<&'a RecordedMessage>>, topic: &str) -> &'a [&'a RecordedMessage] {
    map.get(topic).map_or(&[], Vec::as_slice)
}

/// Decodes every message of a stream; any undecodable payload rejects the episode.
fn decode_all<T: WireMessage>(messages: &[&RecordedMessage], topic: &str) -> Result<(Vec<u64>, Vec<T>), String> {
    if messages.is_empty() {
        return Err(format!("no messages on `{topic}`"));
    }
    let mut times = Vec::with_capacity(messages.len());
    let mut values = Vec::with_capacity(messages.len());
    let mut bad = 0usize;
    let mut first_err = None;
    for m in messages {
        match codec::decode::<T>(&m.payload) {
            Ok(v) => {
                times.push(m.log_time_ns);
                values.push(v);
            }
            Err(e) => {
                bad += 1;
                first_err.get_or_insert(e.to_string());
            }
        }
    }
    if bad > 0 {
        return Err(format!(
            "{bad} of {} payloads on `{topic}` do not decode (first: {})",
            messages.len(),
            first_err.unwrap_or_default()
        ));
    }
    Ok((times, values))
}

/// Aligns one read episode for `side`. `Err` is the reason the file must be skipped.
pub(crate) fn build(
    episode: &Episode,
    side: Side,
    config: &DatasetConfig,
    image_side: Option<usize>,
) -> Result<EpisodeData, String> {
    if episode.truncated {
        return Err(format!(
            "truncated ({}); a truncated episode is not used",
            episode.truncation.as_deref().unwrap_or("unknown reason")
        ));
    }
    let mut by_topic: HashMap<&str, Vec<&RecordedMessage>> = HashMap::new();
    let mut robots: Vec<&str> = Vec::new();
    for m in &episode.messages {
        if let Some(topic) = relative_topic(&m.topic) {
            by_topic.entry(topic).or_default().push(m);
            let robot = &m.topic["falcon/".len()..m.topic.len() - topic.len() - 1];
            if !robots.contains(&robot) {
                robots.push(robot);
            }
        }
    }
    if robots.len() > 1 {
        return Err(format!("messages of several robots in one file: {robots:?}"));
    }
    let stream = |topic: &str| messages_of(&by_topic, topic);

    // Cameras.
    let mut cam_times = Vec::new();
    let mut cam_frames = Vec::new();
    let mut side_px = image_side;
    for camera in side.cameras() {
        let topic = format!("cam/{}", camera.name());
        let (times, frames) = decode_all::<CameraFrame>(stream(&topic), &topic)?;
        for f in &frames {
            if f.width != f.height {
                return Err(format!("`{topic}` frame {} is {}x{}, not square", f.seq, f.width, f.height));
            }
            let s = *side_px.get_or_insert(f.width as usize);
            if f.width as usize != s {
                return Err(format!("`{topic}` frame {} is {} px, the dataset uses {s} px", f.seq, f.width));
            }
        }
        cam_times.push(times);
        cam_frames.push(frames);
    }
    let image_side = side_px.expect("cameras have frames");

    // Proprio and action.
    let (p_topic, a_topic) = (side.proprio_topic(), side.action_topic());
    let (p_times, proprio): (Vec<u64>, Vec<Vec<f32>>) = match side {
        Side::Arm => {
            let (t, v) = decode_all::<ArmState>(stream(p_topic), p_topic)?;
            (t, v.iter().map(|s| spaces::arm_proprio(s).to_vec()).collect())
        }
        Side::Base => {
            let (t, v) = decode_all::<BaseState>(stream(p_topic), p_topic)?;
            (t, v.iter().map(|s| spaces::base_proprio(s).to_vec()).collect())
        }
    };
    let (a_times, action): (Vec<u64>, Vec<Vec<f32>>) = match side {
        Side::Arm => {
            let (t, v) = decode_all::<ArmTarget>(stream(a_topic), a_topic)?;
            (t, v.iter().map(|s| spaces::arm_action(s).to_vec()).collect())
        }
        Side::Base => {
            let (t, v) = decode_all::<BaseCommand>(stream(a_topic), a_topic)?;
            (t, v.iter().map(|s| spaces::base_action(s).to_vec()).collect())
        }
    };

    // Latent: only when requested and recorded.
    let latent = if config.use_latent && !stream(LATENT_TOPIC).is_empty() {
        let (t, v) = decode_all::<Latent>(stream(LATENT_TOPIC), LATENT_TOPIC)?;
        let z: Vec<Vec<f32>> = v.iter().map(Latent::to_vector).collect();
        let width = z[0].len();
        if let Some(bad) = z.iter().find(|z| z.len() != width) {
            return Err(format!("`{LATENT_TOPIC}` changes width within the episode ({} values)", bad.len()));
        }
        Some((t, z))
    } else {
        None
    };

    let cameras =
        cam_times.into_iter().zip(cam_frames).map(|(t, f)| (t, f.into_iter().map(|f| f.rgb8).collect())).collect();
    let streams = SideStreams { image_side, cameras, proprio: (p_times, proprio), action: (a_times, action), latent };
    assemble(episode.path.clone(), episode.meta.clone(), side, config, streams)
}

/// One side's decoded streams of one episode, before alignment: per camera the log times and RGB8 frames
/// (`image_side` square), proprio and action vectors in the side's spaces, `z_t` when requested.
pub(crate) struct SideStreams {
    pub image_side: usize,
    pub cameras: Vec<(Vec<u64>, Vec<Vec<u8>>)>,
    pub proprio: (Vec<u64>, Vec<Vec<f32>>),
    pub action: (Vec<u64>, Vec<Vec<f32>>),
    pub latent: Option<(Vec<u64>, Vec<Vec<f32>>)>,
}

/// Aligns decoded streams on the policy-rate grid (shared by recorded MCAP episodes and imported datasets,
/// so both become samples the same way).
pub(crate) fn assemble(
    path: PathBuf,
    meta: EpisodeMeta,
    side: Side,
    config: &DatasetConfig,
    streams: SideStreams,
) -> Result<EpisodeData, String> {
    let SideStreams { image_side, cameras, proprio: (p_times, proprio), action: (a_times, action), latent } = streams;
    let mut topics: Vec<String> = side.cameras().iter().map(|c| format!("cam/{}", c.name())).collect();
    topics.push(side.proprio_topic().to_string());
    topics.push(side.action_topic().to_string());
    if cameras.len() != side.cameras().len() {
        return Err(format!(
            "{} camera streams for the {} side's {}",
            cameras.len(),
            side.name(),
            side.cameras().len()
        ));
    }
    let mut times: Vec<&[u64]> = cameras.iter().map(|(t, _)| t.as_slice()).collect();
    times.push(&p_times);
    times.push(&a_times);
    if let Some((t, _)) = &latent {
        topics.push(LATENT_TOPIC.to_string());
        times.push(t);
    }
    let max_skew_ns = (config.max_skew_s * 1e9).round() as u64;
    let alignment = align(&times, config.rate_hz, max_skew_ns);
    let runs = alignment.runs();
    let stale_ticks = alignment.stale();
    let valid: Vec<_> = alignment.ticks.into_iter().flatten().collect();
    if valid.is_empty() {
        return Err(format!(
            "no tick at {} Hz where every stream ({}) has a message within {} s",
            config.rate_hz,
            topics.join(", "),
            config.max_skew_s
        ));
    }

    let n_cam = side.cameras().len();
    let latent_dim = latent.as_ref().map_or(0, |(_, z)| z[0].len());
    let mut data = EpisodeData {
        path,
        meta,
        side,
        image_side,
        tick_ns: Vec::with_capacity(valid.len()),
        images: vec![Vec::with_capacity(valid.len()); n_cam],
        proprio: Vec::with_capacity(valid.len() * side.proprio_dim()),
        action: Vec::with_capacity(valid.len() * side.action_dim()),
        latent: latent.as_ref().map(|_| Vec::with_capacity(valid.len() * latent_dim)),
        latent_dim,
        runs,
        stale_ticks,
        skew: Vec::new(),
    };
    for tick in &valid {
        data.tick_ns.push(tick.time_ns);
        for (c, (out, (_, frames))) in data.images.iter_mut().zip(&cameras).enumerate() {
            out.push(frames[tick.index[c]].clone());
        }
        data.proprio.extend_from_slice(&proprio[tick.index[n_cam]]);
        data.action.extend_from_slice(&action[tick.index[n_cam + 1]]);
        if let (Some(out), Some((_, z))) = (data.latent.as_mut(), latent.as_ref()) {
            out.extend_from_slice(&z[tick.index[n_cam + 2]]);
        }
    }
    data.skew = topics
        .into_iter()
        .enumerate()
        .map(|(s, topic)| StreamSkew {
            topic,
            max_ns: valid.iter().map(|t| t.skew_ns[s]).max().unwrap_or(0),
            mean_ns: valid.iter().map(|t| t.skew_ns[s] as f64).sum::<f64>() / valid.len() as f64,
        })
        .collect();
    Ok(data)
}
