//! `meta/info.json`: the dataset's schema (features with dtype, shape and names), frame rate, counters and path
//! templates, as LeRobot's `DatasetInfo` reads and writes it.

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::{bail, ensure, Context};
use serde::{Deserialize, Serialize};

/// The format version this crate writes and reads.
pub const CODEBASE_VERSION: &str = "v3.0";
pub const INFO_PATH: &str = "meta/info.json";
pub const STATS_PATH: &str = "meta/stats.json";
pub const TASKS_PATH: &str = "meta/tasks.parquet";
pub const DEFAULT_DATA_PATH: &str = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet";
pub const DEFAULT_VIDEO_PATH: &str = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4";
pub const DEFAULT_EPISODES_PATH: &str = "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet";
pub const DEFAULT_CHUNK_SIZE: usize = 1000;
pub const DEFAULT_DATA_FILE_SIZE_IN_MB: usize = 100;
pub const DEFAULT_VIDEO_FILE_SIZE_IN_MB: usize = 200;

/// Columns every LeRobot frame carries besides the dataset's own features.
pub const INDEX_COLUMNS: [&str; 5] = ["timestamp", "frame_index", "episode_index", "index", "task_index"];

/// One feature: `dtype` is a numpy dtype name (`float32`, `int64`, ...), `image`, `video` or `string`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Feature {
    pub dtype: String,
    pub shape: Vec<usize>,
    #[serde(default)]
    pub names: Option<serde_json::Value>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub info: Option<serde_json::Value>,
}

impl Feature {
    /// A flat vector feature with one name per element.
    pub fn vector(dtype: &str, names: &[String]) -> Self {
        Self { dtype: dtype.into(), shape: vec![names.len()], names: Some(serde_json::json!(names)), info: None }
    }

    /// A scalar column (`shape [1]`, no names), like `timestamp`.
    pub fn scalar(dtype: &str) -> Self {
        Self { dtype: dtype.into(), shape: vec![1], names: None, info: None }
    }

    /// An RGB image stored in the parquet frames (PNG bytes), `[height, width, channels]`.
    pub fn image(height: u32, width: u32) -> Self {
        Self {
            dtype: "image".into(),
            shape: vec![height as usize, width as usize, 3],
            names: Some(serde_json::json!(["height", "width", "channels"])),
            info: None,
        }
    }

    pub fn is_visual(&self) -> bool {
        matches!(self.dtype.as_str(), "image" | "video")
    }

    /// Number of values in one frame (the product of the shape).
    pub fn len(&self) -> usize {
        self.shape.iter().product()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Element names of a flat feature: a list of strings, or a map holding one such list (the older
    /// `{"motors": [...]}` form).
    pub fn element_names(&self) -> Option<Vec<String>> {
        let list = match self.names.as_ref()? {
            serde_json::Value::Array(a) => a.clone(),
            serde_json::Value::Object(m) if m.len() == 1 => m.values().next()?.as_array()?.clone(),
            _ => return None,
        };
        list.into_iter().map(|v| v.as_str().map(str::to_string)).collect()
    }
}

/// The contents of `meta/info.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Info {
    pub codebase_version: String,
    #[serde(default)]
    pub robot_type: Option<String>,
    #[serde(default)]
    pub total_episodes: usize,
    #[serde(default)]
    pub total_frames: usize,
    #[serde(default)]
    pub total_tasks: usize,
    #[serde(default = "default_chunks_size")]
    pub chunks_size: usize,
    #[serde(default = "default_data_mb")]
    pub data_files_size_in_mb: usize,
    #[serde(default = "default_video_mb")]
    pub video_files_size_in_mb: usize,
    pub fps: u32,
    #[serde(default)]
    pub splits: BTreeMap<String, String>,
    #[serde(default = "default_data_path")]
    pub data_path: String,
    #[serde(default)]
    pub video_path: Option<String>,
    pub features: BTreeMap<String, Feature>,
}

fn default_chunks_size() -> usize {
    DEFAULT_CHUNK_SIZE
}
fn default_data_mb() -> usize {
    DEFAULT_DATA_FILE_SIZE_IN_MB
}
fn default_video_mb() -> usize {
    DEFAULT_VIDEO_FILE_SIZE_IN_MB
}
fn default_data_path() -> String {
    DEFAULT_DATA_PATH.into()
}

impl Info {
    /// Reads and checks `root/meta/info.json`; every refusal names the field.
    pub fn load(root: &Path) -> anyhow::Result<Self> {
        let path = root.join(INFO_PATH);
        let text = std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
        let info: Info =
            serde_json::from_str(&text).with_context(|| format!("{}: not a LeRobot info.json", path.display()))?;
        info.validate().with_context(|| format!("{}", path.display()))?;
        Ok(info)
    }

    pub fn validate(&self) -> anyhow::Result<()> {
        let version = self.codebase_version.as_str();
        if !version.starts_with("v3.") {
            bail!(
                "codebase_version is {version}; this reader supports {CODEBASE_VERSION} (convert older datasets with \
                 lerobot's `convert_dataset_v21_to_v30`)"
            );
        }
        ensure!(self.fps > 0, "fps must be positive");
        ensure!(self.chunks_size > 0, "chunks_size must be positive");
        ensure!(
            self.data_path.contains("{chunk_index") && self.data_path.contains("{file_index"),
            "data_path `{}` lacks {{chunk_index}} / {{file_index}}",
            self.data_path
        );
        for column in ["timestamp", "frame_index", "episode_index", "index", "task_index"] {
            ensure!(self.features.contains_key(column), "features lacks `{column}`");
        }
        for (name, f) in &self.features {
            ensure!(!f.shape.is_empty(), "features.{name}.shape is empty");
            if f.is_visual() {
                ensure!(f.shape.len() == 3, "features.{name}.shape {:?} is not [height, width, channels]", f.shape);
            }
        }
        Ok(())
    }

    pub fn write(&self, root: &Path) -> anyhow::Result<()> {
        let path = root.join(INFO_PATH);
        std::fs::create_dir_all(path.parent().expect("meta/"))?;
        std::fs::write(&path, serde_json::to_string_pretty(self)? + "\n")
            .with_context(|| format!("writing {}", path.display()))
    }

    /// Names of the features stored as images in the parquet frames, sorted.
    pub fn image_keys(&self) -> Vec<&str> {
        self.features.iter().filter(|(_, f)| f.dtype == "image").map(|(k, _)| k.as_str()).collect()
    }

    pub fn video_keys(&self) -> Vec<&str> {
        self.features.iter().filter(|(_, f)| f.dtype == "video").map(|(k, _)| k.as_str()).collect()
    }
}

/// `template` with `{chunk_index:03d}` / `{file_index:03d}` (and `{video_key}`) filled in, as Python's
/// `str.format` would.
pub fn fill_path(template: &str, chunk_index: usize, file_index: usize) -> String {
    let mut out = template.to_string();
    for (key, value) in [("chunk_index", chunk_index), ("file_index", file_index)] {
        while let Some(start) = out.find(&format!("{{{key}")) {
            let Some(len) = out[start..].find('}') else { break };
            let spec = &out[start + 1 + key.len()..start + len];
            let width = spec.strip_prefix(":0").and_then(|w| w.strip_suffix('d')).and_then(|w| w.parse().ok());
            let text = match width {
                Some(w) => format!("{value:0w$}"),
                None => value.to_string(),
            };
            out.replace_range(start..start + len + 1, &text);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn path_templates_fill_like_python_format() {
        assert_eq!(fill_path(DEFAULT_DATA_PATH, 0, 12), "data/chunk-000/file-012.parquet");
        assert_eq!(fill_path("d/{chunk_index}/{file_index:05d}.parquet", 3, 4), "d/3/00004.parquet");
    }

    #[test]
    fn names_as_list_or_single_list_map() {
        let mut f = Feature::vector("float32", &["a".into(), "b".into()]);
        assert_eq!(f.element_names(), Some(vec!["a".to_string(), "b".to_string()]));
        f.names = Some(serde_json::json!({"motors": ["x", "y"]}));
        assert_eq!(f.element_names(), Some(vec!["x".to_string(), "y".to_string()]));
        f.names = None;
        assert_eq!(f.element_names(), None);
    }

    #[test]
    fn older_versions_are_refused_by_name() {
        let mut features = BTreeMap::new();
        for c in INDEX_COLUMNS {
            features.insert(c.to_string(), Feature::scalar("int64"));
        }
        let mut info = Info {
            codebase_version: "v2.1".into(),
            robot_type: None,
            total_episodes: 0,
            total_frames: 0,
            total_tasks: 0,
            chunks_size: 1000,
            data_files_size_in_mb: 100,
            video_files_size_in_mb: 200,
            fps: 10,
            splits: BTreeMap::new(),
            data_path: DEFAULT_DATA_PATH.into(),
            video_path: None,
            features,
        };
        let e = info.validate().unwrap_err().to_string();
        assert!(e.contains("codebase_version is v2.1"), "{e}");
        info.codebase_version = CODEBASE_VERSION.into();
        info.validate().unwrap();
        info.fps = 0;
        assert!(info.validate().unwrap_err().to_string().contains("fps"));
    }
}
