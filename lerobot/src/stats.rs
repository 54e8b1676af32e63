//! `meta/stats.json`: per-feature min, max, mean, std and count over every frame, as LeRobot normalises with.
//! Vectors get one value per element; images one per channel over all pixels, scaled to `[0, 1]` and shaped
//! `[3, 1, 1]` as LeRobot stores them.

use std::collections::BTreeMap;

use serde_json::{json, Value};

/// Running statistics of one feature with `dim` values per frame.
#[derive(Debug, Clone)]
pub struct RunningStats {
    min: Vec<f64>,
    max: Vec<f64>,
    sum: Vec<f64>,
    sum_sq: Vec<f64>,
    /// Frames seen.
    frames: u64,
    /// Values per element behind `sum` (pixels per frame for images, 1 for vectors).
    per_frame: u64,
    image: bool,
}

impl RunningStats {
    pub fn vector(dim: usize) -> Self {
        Self::new(dim, false)
    }

    pub fn image() -> Self {
        Self::new(3, true)
    }

    fn new(dim: usize, image: bool) -> Self {
        Self {
            min: vec![f64::INFINITY; dim],
            max: vec![f64::NEG_INFINITY; dim],
            sum: vec![0.0; dim],
            sum_sq: vec![0.0; dim],
            frames: 0,
            per_frame: 1,
            image,
        }
    }

    fn add(&mut self, i: usize, v: f64) {
        self.min[i] = self.min[i].min(v);
        self.max[i] = self.max[i].max(v);
        self.sum[i] += v;
        self.sum_sq[i] += v * v;
    }

    /// One frame of a vector feature.
    pub fn add_vector(&mut self, values: &[f32]) {
        debug_assert_eq!(values.len(), self.sum.len());
        for (i, &v) in values.iter().enumerate() {
            self.add(i, f64::from(v));
        }
        self.frames += 1;
    }

    /// One RGB8 frame of an image feature.
    pub fn add_image(&mut self, rgb: &[u8]) {
        for px in rgb.chunks_exact(3) {
            for (c, &v) in px.iter().enumerate() {
                self.add(c, f64::from(v) / 255.0);
            }
        }
        self.per_frame = (rgb.len() / 3) as u64;
        self.frames += 1;
    }

    pub fn to_json(&self) -> Value {
        let n = (self.frames * self.per_frame).max(1) as f64;
        let mean: Vec<f64> = self.sum.iter().map(|s| s / n).collect();
        let std: Vec<f64> = self.sum_sq.iter().zip(&mean).map(|(sq, m)| (sq / n - m * m).max(0.0).sqrt()).collect();
        let shape = |v: &[f64]| -> Value {
            if self.image {
                json!(v.iter().map(|x| json!([[x]])).collect::<Vec<_>>())
            } else {
                json!(v)
            }
        };
        json!({
            "min": shape(&self.min),
            "max": shape(&self.max),
            "mean": shape(&mean),
            "std": shape(&std),
            "count": [self.frames],
        })
    }
}

/// Statistics of every feature, keyed by feature name.
pub fn to_json(stats: &BTreeMap<String, RunningStats>) -> Value {
    Value::Object(stats.iter().map(|(k, s)| (k.clone(), s.to_json())).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn vector_and_image_statistics_by_hand() {
        let mut v = RunningStats::vector(2);
        v.add_vector(&[1.0, -2.0]);
        v.add_vector(&[3.0, -2.0]);
        let j = v.to_json();
        assert_eq!(j["min"], json!([1.0, -2.0]));
        assert_eq!(j["max"], json!([3.0, -2.0]));
        assert_eq!(j["mean"], json!([2.0, -2.0]));
        assert_eq!(j["std"], json!([1.0, 0.0]));
        assert_eq!(j["count"], json!([2]));

        let mut im = RunningStats::image();
        im.add_image(&[0, 255, 51, 255, 255, 102]);
        let j = im.to_json();
        let mean: Vec<f64> = (0..3).map(|c| j["mean"][c][0][0].as_f64().unwrap()).collect();
        assert!(mean.iter().zip([0.5, 1.0, 0.3]).all(|(a, b)| (a - b).abs() < 1e-12), "{mean:?}");
        assert_eq!(j["max"][0], json!([[1.0]]));
        assert_eq!(j["count"], json!([1]));
    }
}
