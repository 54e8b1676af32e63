//! Writes a LeRobotDataset v3.0: frames of many episodes per parquet file (one row group per episode, a new file
//! past `data_files_size_in_mb`), images embedded as PNG in `datasets.Image` structs, then the metadata that
//! `lerobot.datasets.LeRobotDataset(repo_id, root=...)` reads: `meta/info.json`, `meta/stats.json`,
//! `meta/tasks.parquet` and `meta/episodes/chunk-000/file-000.parquet`.

use std::collections::BTreeMap;
use std::fs::File;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::{bail, ensure, Context};
use arrow_array::builder::{ListBuilder, StringBuilder};
use arrow_array::{ArrayRef, Float32Array, Int64Array, RecordBatch, StringArray};
use arrow_schema::{DataType, Field, Schema, SchemaRef};
use parquet::arrow::ArrowWriter;
use parquet::basic::Compression;
use parquet::file::properties::WriterProperties;

use crate::columns::{image_column, image_type, vector_column, vector_type};
use crate::episode::Episode;
use crate::image::encode_png;
use crate::info::{
    fill_path, Feature, Info, CODEBASE_VERSION, DEFAULT_CHUNK_SIZE, DEFAULT_DATA_PATH, DEFAULT_EPISODES_PATH,
    DEFAULT_VIDEO_FILE_SIZE_IN_MB, STATS_PATH, TASKS_PATH,
};
use crate::stats::{self, RunningStats};

/// What a dataset holds besides the index columns.
#[derive(Debug, Clone, PartialEq)]
pub struct DatasetSpec {
    pub fps: u32,
    pub robot_type: Option<String>,
    /// Flat float32 features: name and one name per element.
    pub vectors: Vec<(String, Vec<String>)>,
    /// RGB image features: name, height, width.
    pub images: Vec<(String, u32, u32)>,
    /// A data file is closed and the next one started once it holds this many MB (LeRobot's default: 100).
    pub data_files_size_in_mb: usize,
}

/// One row of `meta/episodes`.
#[derive(Debug, Clone)]
struct EpisodeRow {
    tasks: Vec<String>,
    length: usize,
    chunk_index: usize,
    file_index: usize,
    from: usize,
    to: usize,
}

/// What [`DatasetWriter::finish`] wrote.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct WriteSummary {
    pub episodes: usize,
    pub frames: usize,
    pub tasks: usize,
    pub data_files: usize,
}

pub struct DatasetWriter {
    root: PathBuf,
    spec: DatasetSpec,
    info: Info,
    schema: SchemaRef,
    data: Option<ArrowWriter<File>>,
    chunk_index: usize,
    file_index: usize,
    data_files: usize,
    tasks: Vec<String>,
    episodes: Vec<EpisodeRow>,
    stats: BTreeMap<String, RunningStats>,
    frames: usize,
}

fn properties() -> WriterProperties {
    WriterProperties::builder().set_compression(Compression::SNAPPY).build()
}

impl DatasetWriter {
    /// Starts a dataset in `root`, which must not exist or be an empty directory (nothing is overwritten).
    pub fn create(root: &Path, spec: DatasetSpec) -> anyhow::Result<Self> {
        if root.exists() {
            let mut entries = std::fs::read_dir(root).with_context(|| format!("listing {}", root.display()))?;
            ensure!(entries.next().is_none(), "{} exists and is not empty; choose a new folder", root.display());
        }
        ensure!(spec.fps > 0, "fps must be positive");
        ensure!(spec.data_files_size_in_mb > 0, "data_files_size_in_mb must be positive");
        let mut names: Vec<&str> = spec.vectors.iter().map(|(n, _)| n.as_str()).collect();
        names.extend(spec.images.iter().map(|(n, _, _)| n.as_str()));
        for (i, n) in names.iter().enumerate() {
            ensure!(!crate::info::INDEX_COLUMNS.contains(n), "feature `{n}` is one of LeRobot's index columns");
            ensure!(!names[..i].contains(n), "feature `{n}` is given twice");
        }
        std::fs::create_dir_all(root).with_context(|| format!("creating {}", root.display()))?;

        let mut features = BTreeMap::new();
        let mut fields = Vec::new();
        let mut stats = BTreeMap::new();
        for (name, elements) in &spec.vectors {
            ensure!(!elements.is_empty(), "feature `{name}` has no elements");
            features.insert(name.clone(), Feature::vector("float32", elements));
            fields.push(Field::new(name, vector_type(elements.len()), true));
            stats.insert(name.clone(), RunningStats::vector(elements.len()));
        }
        for (name, h, w) in &spec.images {
            features.insert(name.clone(), Feature::image(*h, *w));
            fields.push(Field::new(name, image_type(), true));
            stats.insert(name.clone(), RunningStats::image());
        }
        features.insert("timestamp".into(), Feature::scalar("float32"));
        fields.push(Field::new("timestamp", DataType::Float32, true));
        stats.insert("timestamp".into(), RunningStats::vector(1));
        for column in ["frame_index", "episode_index", "index", "task_index"] {
            features.insert(column.into(), Feature::scalar("int64"));
            fields.push(Field::new(column, DataType::Int64, true));
            stats.insert(column.into(), RunningStats::vector(1));
        }
        let info = Info {
            codebase_version: CODEBASE_VERSION.into(),
            robot_type: spec.robot_type.clone(),
            total_episodes: 0,
            total_frames: 0,
            total_tasks: 0,
            chunks_size: DEFAULT_CHUNK_SIZE,
            data_files_size_in_mb: spec.data_files_size_in_mb,
            video_files_size_in_mb: DEFAULT_VIDEO_FILE_SIZE_IN_MB,
            fps: spec.fps,
            splits: BTreeMap::new(),
            data_path: DEFAULT_DATA_PATH.into(),
            video_path: None,
            features,
        };
        Ok(Self {
            root: root.to_path_buf(),
            spec,
            info,
            schema: Arc::new(Schema::new(fields)),
            data: None,
            chunk_index: 0,
            file_index: 0,
            data_files: 0,
            tasks: Vec::new(),
            episodes: Vec::new(),
            stats,
            frames: 0,
        })
    }

    /// Checks `episode` against the spec; every refusal names the feature.
    fn check(&self, episode: &Episode) -> anyhow::Result<()> {
        let n = episode.frames();
        ensure!(n > 0, "an episode needs at least one frame");
        ensure!(episode.timestamps.iter().all(|t| t.is_finite()), "timestamps must be finite");
        for (name, elements) in &self.spec.vectors {
            let values = episode.vectors.get(name).with_context(|| format!("episode lacks feature `{name}`"))?;
            ensure!(
                values.len() == n * elements.len(),
                "feature `{name}`: {} values for {n} frames of {}",
                values.len(),
                elements.len()
            );
        }
        for (name, h, w) in &self.spec.images {
            let images = episode.images.get(name).with_context(|| format!("episode lacks image `{name}`"))?;
            ensure!(images.len() == n, "image `{name}`: {} images for {n} frames", images.len());
            if let Some(bad) = images.iter().position(|im| (im.height, im.width) != (*h, *w)) {
                bail!(
                    "image `{name}` frame {bad} is {}x{}, the feature is {w}x{h}",
                    images[bad].width,
                    images[bad].height
                );
            }
        }
        for name in episode.vectors.keys() {
            ensure!(self.spec.vectors.iter().any(|(n, _)| n == name), "episode has undeclared feature `{name}`");
        }
        for name in episode.images.keys() {
            ensure!(self.spec.images.iter().any(|(n, _, _)| n == name), "episode has undeclared image `{name}`");
        }
        Ok(())
    }

    fn task_index(&mut self, task: &str) -> usize {
        match self.tasks.iter().position(|t| t == task) {
            Some(i) => i,
            None => {
                self.tasks.push(task.to_string());
                self.tasks.len() - 1
            }
        }
    }

    /// The size at which a data file is closed, bytes.
    fn data_file_limit(&self) -> usize {
        self.info.data_files_size_in_mb * 1024 * 1024
    }

    fn data_path(&self) -> PathBuf {
        self.root.join(fill_path(&self.info.data_path, self.chunk_index, self.file_index))
    }

    /// Appends one episode (its frames become one row group of the current data file).
    pub fn write_episode(&mut self, episode: &Episode) -> anyhow::Result<()> {
        self.check(episode)?;
        let n = episode.frames();
        let episode_index = self.episodes.len();
        let task_index = self.task_index(&episode.task);
        let mut columns: Vec<ArrayRef> = Vec::new();
        for (name, elements) in &self.spec.vectors {
            let values = &episode.vectors[name];
            let stats = self.stats.get_mut(name).expect("declared");
            values.chunks(elements.len()).for_each(|row| stats.add_vector(row));
            columns.push(vector_column(values.clone(), elements.len())?);
        }
        for (name, _, _) in &self.spec.images {
            let images = &episode.images[name];
            let stats = self.stats.get_mut(name).expect("declared");
            let mut encoded = Vec::with_capacity(n);
            for im in images {
                stats.add_image(&im.rgb);
                encoded.push(encode_png(im)?);
            }
            columns.push(image_column(&encoded)?);
        }
        let from = self.frames;
        let index_columns: [(&str, Vec<f32>); 5] = [
            ("timestamp", episode.timestamps.clone()),
            ("frame_index", (0..n).map(|i| i as f32).collect()),
            ("episode_index", vec![episode_index as f32; n]),
            ("index", (from..from + n).map(|i| i as f32).collect()),
            ("task_index", vec![task_index as f32; n]),
        ];
        for (name, values) in &index_columns {
            let stats = self.stats.get_mut(*name).expect("declared");
            values.iter().for_each(|v| stats.add_vector(&[*v]));
        }
        columns.push(Arc::new(Float32Array::from(episode.timestamps.clone())));
        columns.push(Arc::new(Int64Array::from_iter_values(0..n as i64)));
        columns.push(Arc::new(Int64Array::from(vec![episode_index as i64; n])));
        columns.push(Arc::new(Int64Array::from_iter_values(from as i64..(from + n) as i64)));
        columns.push(Arc::new(Int64Array::from(vec![task_index as i64; n])));
        let batch = RecordBatch::try_new(self.schema.clone(), columns)?;

        if self.data.is_none() {
            let path = self.data_path();
            std::fs::create_dir_all(path.parent().expect("data/chunk"))?;
            let file = File::create(&path).with_context(|| format!("creating {}", path.display()))?;
            self.data = Some(ArrowWriter::try_new(file, self.schema.clone(), Some(properties()))?);
            self.data_files += 1;
        }
        let writer = self.data.as_mut().expect("opened");
        writer.write(&batch)?;
        writer.flush()?;
        self.episodes.push(EpisodeRow {
            tasks: vec![episode.task.clone()],
            length: n,
            chunk_index: self.chunk_index,
            file_index: self.file_index,
            from,
            to: from + n,
        });
        self.frames += n;
        if writer.bytes_written() >= self.data_file_limit() {
            self.data.take().expect("opened").close()?;
            self.file_index += 1;
            if self.file_index == self.info.chunks_size {
                self.chunk_index += 1;
                self.file_index = 0;
            }
        }
        Ok(())
    }

    /// Closes the frames and writes the metadata.
    pub fn finish(mut self) -> anyhow::Result<WriteSummary> {
        ensure!(!self.episodes.is_empty(), "no episode was written");
        if let Some(writer) = self.data.take() {
            writer.close()?;
        }
        self.write_tasks()?;
        self.write_episodes()?;
        let n = self.episodes.len();
        self.info.total_episodes = n;
        self.info.total_frames = self.frames;
        self.info.total_tasks = self.tasks.len();
        self.info.splits = BTreeMap::from([("train".to_string(), format!("0:{n}"))]);
        self.info.write(&self.root)?;
        let stats_path = self.root.join(STATS_PATH);
        std::fs::write(&stats_path, serde_json::to_string_pretty(&stats::to_json(&self.stats))? + "\n")
            .with_context(|| format!("writing {}", stats_path.display()))?;
        Ok(WriteSummary { episodes: n, frames: self.frames, tasks: self.tasks.len(), data_files: self.data_files })
    }

    /// `meta/tasks.parquet`: a pandas frame indexed by the task string with a `task_index` column (the pandas
    /// metadata makes `pandas.read_parquet` restore that index, as LeRobot's `load_tasks` expects).
    fn write_tasks(&self) -> anyhow::Result<()> {
        let pandas = serde_json::json!({
            "index_columns": ["task"],
            "column_indexes": [{"name": null, "field_name": null, "pandas_type": "unicode", "numpy_type": "object",
                                "metadata": {"encoding": "UTF-8"}}],
            "columns": [
                {"name": "task_index", "field_name": "task_index", "pandas_type": "int64", "numpy_type": "int64",
                 "metadata": null},
                {"name": "task", "field_name": "task", "pandas_type": "unicode", "numpy_type": "object",
                 "metadata": null},
            ],
            "creator": {"library": "falcon-lerobot", "version": env!("CARGO_PKG_VERSION")},
            "pandas_version": "2.2.3",
        });
        // In the Arrow schema's metadata: pyarrow takes a file's metadata from the embedded Arrow schema.
        let metadata = std::collections::HashMap::from([("pandas".to_string(), pandas.to_string())]);
        let schema = Arc::new(Schema::new_with_metadata(
            vec![Field::new("task_index", DataType::Int64, true), Field::new("task", DataType::Utf8, true)],
            metadata,
        ));
        let batch = RecordBatch::try_new(
            schema.clone(),
            vec![
                Arc::new(Int64Array::from_iter_values(0..self.tasks.len() as i64)),
                Arc::new(StringArray::from_iter_values(&self.tasks)),
            ],
        )?;
        write_parquet(&self.root.join(TASKS_PATH), schema, batch)
    }

    fn write_episodes(&self) -> anyhow::Result<()> {
        let int = |name: &str| Field::new(name, DataType::Int64, true);
        let task_list = DataType::List(Arc::new(Field::new("item", DataType::Utf8, true)));
        let schema = Arc::new(Schema::new(vec![
            int("episode_index"),
            Field::new("tasks", task_list, true),
            int("length"),
            int("data/chunk_index"),
            int("data/file_index"),
            int("dataset_from_index"),
            int("dataset_to_index"),
            int("meta/episodes/chunk_index"),
            int("meta/episodes/file_index"),
        ]));
        let e = &self.episodes;
        let column = |f: &dyn Fn(usize, &EpisodeRow) -> usize| -> ArrayRef {
            Arc::new(Int64Array::from_iter_values(e.iter().enumerate().map(|(i, r)| f(i, r) as i64)))
        };
        let mut tasks = ListBuilder::new(StringBuilder::new());
        for row in e {
            for t in &row.tasks {
                tasks.values().append_value(t);
            }
            tasks.append(true);
        }
        let batch = RecordBatch::try_new(
            schema.clone(),
            vec![
                column(&|i, _| i),
                Arc::new(tasks.finish()),
                column(&|_, r| r.length),
                column(&|_, r| r.chunk_index),
                column(&|_, r| r.file_index),
                column(&|_, r| r.from),
                column(&|_, r| r.to),
                column(&|_, _| 0),
                column(&|_, _| 0),
            ],
        )?;
        write_parquet(&self.root.join(fill_path(DEFAULT_EPISODES_PATH, 0, 0)), schema, batch)
    }
}

fn write_parquet(path: &Path, schema: SchemaRef, batch: RecordBatch) -> anyhow::Result<()> {
    std::fs::create_dir_all(path.parent().expect("a folder"))?;
    let file = File::create(path).with_context(|| format!("creating {}", path.display()))?;
    let mut writer = ArrowWriter::try_new(file, schema, Some(properties()))?;
    writer.write(&batch)?;
    writer.close()?;
    Ok(())
}
