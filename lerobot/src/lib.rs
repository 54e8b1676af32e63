//! LeRobotDataset v3.0 (Hugging Face LeRobot's dataset format) on disk, written and read without Python:
//! `meta/info.json` (schema, fps, path templates), `meta/stats.json`, `meta/tasks.parquet`,
//! `meta/episodes/chunk-*/file-*.parquet` and frames in `data/chunk-*/file-*.parquet`, images embedded per frame
//! as PNG in `datasets.Image` structs. The crate knows nothing of FALCON's spaces: the policy crate maps its
//! sides onto features (docs/datasets.md).

mod columns;
pub mod episode;
mod image;
pub mod info;
pub mod reader;
pub mod stats;
pub mod writer;

pub use episode::{Episode, RgbImage};
pub use info::{Feature, Info, CODEBASE_VERSION};
pub use reader::{is_lerobot_dataset, EpisodeInfo, LeRobotDataset};
pub use writer::{DatasetSpec, DatasetWriter, WriteSummary};
