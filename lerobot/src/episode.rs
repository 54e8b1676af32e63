//! One episode in memory: its task, per-frame timestamps, flat numeric features and RGB images.

use std::collections::BTreeMap;

use anyhow::ensure;

/// An RGB8 image, row-major `height x width x 3`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RgbImage {
    pub width: u32,
    pub height: u32,
    pub rgb: Vec<u8>,
}

impl RgbImage {
    pub fn new(width: u32, height: u32, rgb: Vec<u8>) -> anyhow::Result<Self> {
        ensure!(
            rgb.len() == width as usize * height as usize * 3,
            "{}x{} RGB image has {} bytes, not {}",
            width,
            height,
            rgb.len(),
            width as usize * height as usize * 3
        );
        Ok(Self { width, height, rgb })
    }
}

/// One episode's frames. `vectors[name]` is `[frames, len]` row-major for a feature of `len` values (numeric
/// features of any dtype are read as f32); `images[name][frame]` one image per frame.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Episode {
    pub task: String,
    /// Seconds from the episode's first frame.
    pub timestamps: Vec<f32>,
    pub vectors: BTreeMap<String, Vec<f32>>,
    pub images: BTreeMap<String, Vec<RgbImage>>,
}

impl Episode {
    pub fn frames(&self) -> usize {
        self.timestamps.len()
    }

    /// The values of feature `name` at `frame`.
    pub fn vector_at(&self, name: &str, frame: usize) -> Option<&[f32]> {
        let values = self.vectors.get(name)?;
        let len = values.len() / self.frames().max(1);
        values.get(frame * len..(frame + 1) * len)
    }
}
