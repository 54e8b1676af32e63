//! Reads a LeRobotDataset v3.0 folder: the metadata, then the frames of chosen features grouped by episode.
//! Images stored in the parquet frames (PNG or JPEG bytes) are decoded; features stored as MP4 video are named
//! in a clear refusal (decoding AV1/H.264 needs a video decoder this build does not carry).

use std::collections::BTreeMap;
use std::fs::File;
use std::path::{Path, PathBuf};

use anyhow::{bail, ensure, Context};
use arrow_array::{Array, RecordBatch};
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use parquet::arrow::ProjectionMask;

use crate::columns;
use crate::episode::{Episode, RgbImage};
use crate::image;
use crate::info::{Info, TASKS_PATH};

/// One row of `meta/episodes`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct EpisodeInfo {
    pub episode_index: usize,
    pub tasks: Vec<String>,
    pub length: usize,
}

#[derive(Debug, Clone)]
pub struct LeRobotDataset {
    pub root: PathBuf,
    pub info: Info,
    /// Task strings by task index.
    pub tasks: BTreeMap<usize, String>,
    pub episodes: Vec<EpisodeInfo>,
}

/// Whether `path` looks like a LeRobotDataset folder (it has `meta/info.json`).
pub fn is_lerobot_dataset(path: &Path) -> bool {
    path.join(crate::info::INFO_PATH).is_file()
}

fn read_batches(path: &Path, columns: Option<&[&str]>) -> anyhow::Result<Vec<RecordBatch>> {
    let file = File::open(path).with_context(|| format!("opening {}", path.display()))?;
    let builder =
        ParquetRecordBatchReaderBuilder::try_new(file).with_context(|| format!("{}: not parquet", path.display()))?;
    let builder = match columns {
        Some(names) => {
            let schema = builder.parquet_schema();
            let roots: Vec<usize> = names
                .iter()
                .map(|n| builder.schema().index_of(n).with_context(|| format!("{}: no column `{n}`", path.display())))
                .collect::<anyhow::Result<_>>()?;
            let mask = ProjectionMask::roots(schema, roots);
            builder.with_projection(mask)
        }
        None => builder,
    };
    let reader = builder.build()?;
    reader.map(|b| b.with_context(|| format!("reading {}", path.display()))).collect()
}

fn column<'a>(batch: &'a RecordBatch, name: &str, file: &Path) -> anyhow::Result<&'a dyn Array> {
    batch.column_by_name(name).map(|c| c.as_ref()).with_context(|| format!("{}: no column `{name}`", file.display()))
}

impl LeRobotDataset {
    /// Opens the metadata of the dataset at `root` (frames are read by [`Self::read_episodes`]).
    pub fn open(root: &Path) -> anyhow::Result<Self> {
        let info = Info::load(root)?;
        let tasks_path = root.join(TASKS_PATH);
        let mut tasks = BTreeMap::new();
        for batch in read_batches(&tasks_path, None)? {
            let index = columns::numbers(column(&batch, "task_index", &tasks_path)?)?;
            // The task string is the frame's index column: named `task` (ours) or `__index_level_0__`.
            let text = ["task", "__index_level_0__"]
                .iter()
                .find_map(|n| batch.column_by_name(n))
                .with_context(|| format!("{}: no task string column", tasks_path.display()))?;
            for (i, t) in index.iter().zip(columns::strings(text.as_ref())?) {
                tasks.insert(*i as usize, t);
            }
        }
        let episodes_dir = root.join("meta/episodes");
        let mut files: Vec<PathBuf> = Vec::new();
        for chunk in sorted_dir(&episodes_dir)? {
            files.extend(sorted_dir(&chunk)?.into_iter().filter(|p| p.extension().is_some_and(|e| e == "parquet")));
        }
        ensure!(!files.is_empty(), "{}: no episode metadata", episodes_dir.display());
        let mut episodes = Vec::new();
        for file in &files {
            let wanted = ["episode_index", "tasks", "length"];
            for batch in read_batches(file, Some(&wanted))? {
                let index = columns::numbers(column(&batch, "episode_index", file)?)?;
                let lengths = columns::numbers(column(&batch, "length", file)?)?;
                let task_lists = columns::string_lists(column(&batch, "tasks", file)?)?;
                for ((i, l), t) in index.into_iter().zip(lengths).zip(task_lists) {
                    episodes.push(EpisodeInfo { episode_index: i as usize, tasks: t, length: l as usize });
                }
            }
        }
        episodes.sort_by_key(|e| e.episode_index);
        ensure!(
            episodes.len() == info.total_episodes,
            "meta/episodes lists {} episodes, info.json total_episodes says {}",
            episodes.len(),
            info.total_episodes
        );
        Ok(Self { root: root.to_path_buf(), info, tasks, episodes })
    }

    /// The frames of every episode with the given features (numeric ones as f32 vectors, images decoded), in
    /// episode order. Each episode's frames come sorted by `frame_index`.
    pub fn read_episodes(&self, features: &[&str]) -> anyhow::Result<Vec<Episode>> {
        for name in features {
            let f =
                self.info.features.get(*name).with_context(|| {
                    format!("the dataset has no feature `{name}` (it has: {})", self.feature_list())
                })?;
            if f.dtype == "video" {
                bail!(
                    "feature `{name}` is stored as MP4 video; this reader takes images stored in the parquet frames \
                     (dtype `image`). Re-encode the dataset with images, e.g. lerobot's dataset tools, or export \
                     the frames as images"
                );
            }
            ensure!(f.dtype != "string", "feature `{name}` is a string, not numeric or an image");
        }
        let mut wanted: Vec<&str> = vec!["timestamp", "frame_index", "episode_index", "task_index"];
        for f in features {
            if !wanted.contains(f) {
                wanted.push(f);
            }
        }
        // Numeric and image features apart, each row's values by position in these lists.
        let (image_names, vector_names): (Vec<&str>, Vec<&str>) =
            features.iter().partition(|name| self.info.features[**name].dtype == "image");
        let dims: Vec<usize> = vector_names.iter().map(|n| self.info.features[*n].len()).collect();
        let mut by_episode: BTreeMap<usize, Vec<(usize, f32, usize, Frame)>> = BTreeMap::new();
        for file in self.data_files()? {
            for batch in read_batches(&file, Some(&wanted))? {
                let ts = columns::numbers(column(&batch, "timestamp", &file)?)?;
                let frame = columns::numbers(column(&batch, "frame_index", &file)?)?;
                let episode = columns::numbers(column(&batch, "episode_index", &file)?)?;
                let task = columns::numbers(column(&batch, "task_index", &file)?)?;
                let mut values: Vec<Vec<f32>> = Vec::with_capacity(vector_names.len());
                for (name, &dim) in vector_names.iter().zip(&dims) {
                    let col = column(&batch, name, &file)?;
                    values.push(columns::vectors(col, dim).with_context(|| format!("feature `{name}`"))?);
                }
                let mut images: Vec<Vec<EncodedImage>> = Vec::with_capacity(image_names.len());
                for name in &image_names {
                    let col = column(&batch, name, &file)?;
                    images.push(columns::image_bytes(col).with_context(|| format!("feature `{name}`"))?);
                }
                for row in 0..batch.num_rows() {
                    let mut fr = Frame::default();
                    for (v, &dim) in values.iter().zip(&dims) {
                        fr.vectors.push(v[row * dim..(row + 1) * dim].to_vec());
                    }
                    for (name, rows) in image_names.iter().zip(&images) {
                        let im = match &rows[row] {
                            Ok(bytes) => image::decode(bytes),
                            Err(path) => std::fs::read(self.root.join(path))
                                .with_context(|| format!("image file {path}"))
                                .and_then(|b| image::decode(&b)),
                        }
                        .with_context(|| format!("{}: feature `{name}` row {row}", file.display()))?;
                        fr.images.push(im);
                    }
                    by_episode.entry(episode[row] as usize).or_default().push((
                        frame[row] as usize,
                        ts[row],
                        task[row] as usize,
                        fr,
                    ));
                }
            }
        }
        let mut out = Vec::with_capacity(by_episode.len());
        for (index, mut rows) in by_episode {
            rows.sort_by_key(|r| r.0);
            let task_index = rows[0].2;
            let task = self
                .tasks
                .get(&task_index)
                .cloned()
                .or_else(|| {
                    self.episodes.iter().find(|e| e.episode_index == index).and_then(|e| e.tasks.first().cloned())
                })
                .unwrap_or_default();
            let mut vectors: Vec<Vec<f32>> = vec![Vec::new(); vector_names.len()];
            let mut frames: Vec<Vec<RgbImage>> = vec![Vec::new(); image_names.len()];
            let mut timestamps = Vec::with_capacity(rows.len());
            for (_, t, _, fr) in rows {
                timestamps.push(t);
                vectors.iter_mut().zip(fr.vectors).for_each(|(all, v)| all.extend(v));
                frames.iter_mut().zip(fr.images).for_each(|(all, im)| all.push(im));
            }
            out.push(Episode {
                task,
                timestamps,
                vectors: vector_names.iter().map(|n| n.to_string()).zip(vectors).collect(),
                images: image_names.iter().map(|n| n.to_string()).zip(frames).collect(),
            });
        }
        Ok(out)
    }

    fn feature_list(&self) -> String {
        self.info.features.keys().cloned().collect::<Vec<_>>().join(", ")
    }

    /// Every parquet file under `data/`, sorted.
    fn data_files(&self) -> anyhow::Result<Vec<PathBuf>> {
        let mut files = Vec::new();
        for chunk in sorted_dir(&self.root.join("data"))? {
            if chunk.is_dir() {
                files.extend(sorted_dir(&chunk)?.into_iter().filter(|p| p.extension().is_some_and(|e| e == "parquet")));
            }
        }
        ensure!(!files.is_empty(), "{}: no parquet frames under data/", self.root.display());
        Ok(files)
    }
}

/// A row's encoded image bytes, or the path of an image stored beside the frames.
type EncodedImage = Result<Vec<u8>, String>;

/// One row's values, in the order of the requested numeric and image features.
#[derive(Default)]
struct Frame {
    vectors: Vec<Vec<f32>>,
    images: Vec<RgbImage>,
}

fn sorted_dir(dir: &Path) -> anyhow::Result<Vec<PathBuf>> {
    let mut entries: Vec<PathBuf> = std::fs::read_dir(dir)
        .with_context(|| format!("listing {}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .collect();
    entries.sort();
    Ok(entries)
}
