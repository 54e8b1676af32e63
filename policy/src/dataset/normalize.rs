//! Min-max normalisation to `[-1, 1]` per dimension (Chi et al.), fitted on the training split and stored in the
//! checkpoint so that inference normalises observations and unnormalises actions exactly as in training.

use serde::{Deserialize, Serialize};

/// Ranges narrower than this are treated as constant: such a dimension maps to 0 (and back to its value).
pub const RANGE_EPS: f32 = 1e-4;

/// Per-dimension min-max statistics.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Normalizer {
    pub min: Vec<f32>,
    pub max: Vec<f32>,
}

impl Normalizer {
    /// Statistics of `rows` (each of length `dim`). With no rows every dimension is constant 0.
    pub fn fit<'a>(dim: usize, rows: impl IntoIterator<Item = &'a [f32]>) -> Self {
        let mut min = vec![f32::INFINITY; dim];
        let mut max = vec![f32::NEG_INFINITY; dim];
        for row in rows {
            assert_eq!(row.len(), dim, "row of {} values, expected {dim}", row.len());
            for (i, &v) in row.iter().enumerate() {
                min[i] = min[i].min(v);
                max[i] = max[i].max(v);
            }
        }
        for i in 0..dim {
            if min[i] > max[i] {
                (min[i], max[i]) = (0.0, 0.0);
            }
        }
        Self { min, max }
    }

    pub fn dim(&self) -> usize {
        self.min.len()
    }

    fn scale_offset(&self, i: usize) -> (f32, f32) {
        let range = self.max[i] - self.min[i];
        if range < RANGE_EPS {
            // Constant: centre on the value, keep unit scale.
            (1.0, -0.5 * (self.min[i] + self.max[i]))
        } else {
            let scale = 2.0 / range;
            (scale, -1.0 - self.min[i] * scale)
        }
    }

    /// In place, for a buffer of whole rows (`values.len()` a multiple of `dim`).
    pub fn normalize(&self, values: &mut [f32]) {
        let dim = self.dim();
        assert!(
            dim > 0 && values.chunks_exact(dim).remainder().is_empty(),
            "{} values are not rows of {dim}",
            values.len()
        );
        for row in values.chunks_mut(dim) {
            for (i, v) in row.iter_mut().enumerate() {
                let (scale, offset) = self.scale_offset(i);
                *v = *v * scale + offset;
            }
        }
    }

    /// Inverse of [`normalize`](Self::normalize), in place.
    pub fn unnormalize(&self, values: &mut [f32]) {
        let dim = self.dim();
        assert!(
            dim > 0 && values.chunks_exact(dim).remainder().is_empty(),
            "{} values are not rows of {dim}",
            values.len()
        );
        for row in values.chunks_mut(dim) {
            for (i, v) in row.iter_mut().enumerate() {
                if self.max[i] - self.min[i] < RANGE_EPS {
                    // A dimension that never varied in the data: predict its value, whatever the model says.
                    *v = 0.5 * (self.min[i] + self.max[i]);
                    continue;
                }
                let (scale, offset) = self.scale_offset(i);
                *v = (*v - offset) / scale;
            }
        }
    }
}

/// The statistics a checkpoint keeps: proprio and action normalisers of one side (the latent is used raw: its
/// parts are already bounded, `h` from CLIP, `rho` probabilities, `p` in [0, 1]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Normalizers {
    pub side: super::Side,
    pub proprio: Normalizer,
    pub action: Normalizer,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn min_max_maps_to_unit_range_and_round_trips() {
        let rows: Vec<Vec<f32>> = vec![vec![0.0, 5.0, -2.0], vec![10.0, 5.0, 2.0], vec![2.5, 5.0, 0.0]];
        let n = Normalizer::fit(3, rows.iter().map(|r| r.as_slice()));
        assert_eq!(n.min, vec![0.0, 5.0, -2.0]);
        assert_eq!(n.max, vec![10.0, 5.0, 2.0]);
        let mut flat: Vec<f32> = rows.concat();
        let orig = flat.clone();
        n.normalize(&mut flat);
        assert_eq!(&flat[0..3], &[-1.0, 0.0, -1.0]);
        assert_eq!(&flat[3..6], &[1.0, 0.0, 1.0]);
        assert_eq!(&flat[6..9], &[-0.5, 0.0, 0.0]);
        assert!(flat.iter().all(|v| v.is_finite() && (-1.0..=1.0).contains(v)));
        n.unnormalize(&mut flat);
        for (a, b) in flat.iter().zip(&orig) {
            assert!((a - b).abs() < 1e-5, "{a} vs {b}");
        }
        // Serialisable for the checkpoint.
        let json = serde_json::to_string(&n).unwrap();
        assert_eq!(serde_json::from_str::<Normalizer>(&json).unwrap(), n);
        // No data: constant zero, still finite.
        let empty = Normalizer::fit(2, std::iter::empty());
        let mut v = [0.0, 0.0];
        empty.normalize(&mut v);
        assert_eq!(v, [0.0, 0.0]);
    }
}
