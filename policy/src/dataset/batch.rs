//! Batches as flat row-major `f32` arrays with their shapes, ready to be wrapped into tensors.

use falcon_common::msg::Camera;
use rand::Rng;

use super::augment::{crop_origin, crop_to_chw};
use super::Dataset;

/// A batch of `B` samples. Proprio and actions are normalised to `[-1, 1]` with the dataset's statistics;
/// images are f32 in `[0, 1]`, CHW, random-cropped in training and centre-cropped otherwise.
#[derive(Debug, Clone)]
pub struct Batch {
    pub batch_size: usize,
    pub obs_horizon: usize,
    pub pred_horizon: usize,
    /// Camera of each entry of `images`.
    pub cameras: Vec<Camera>,
    /// `[B, T_obs, 3, H, W]`, the same for every camera.
    pub image_shape: [usize; 5],
    /// One flat `[B, T_obs, 3, H, W]` array per camera.
    pub images: Vec<Vec<f32>>,
    /// `[B, T_obs, P]`.
    pub proprio_shape: [usize; 3],
    pub proprio: Vec<f32>,
    /// `[B, T_obs, L]` when the dataset has a latent; rows of episodes without one are zeros.
    pub latent_shape: Option<[usize; 3]>,
    pub latent: Option<Vec<f32>>,
    /// `[B]`: 1 where the sample's episode recorded `z_t`, 0 where its latent rows are zero-filled.
    pub latent_mask: Vec<f32>,
    /// `[B, T_pred, A]`.
    pub action_shape: [usize; 3],
    pub actions: Vec<f32>,
}

impl Batch {
    /// Mirrors `camera`'s images left to right (a probe of whether a policy places things by what that camera
    /// shows); false if the batch has no such camera.
    pub fn mirror(&mut self, camera: Camera) -> bool {
        let Some(c) = self.cameras.iter().position(|&k| k == camera) else { return false };
        let width = self.image_shape[4];
        for row in self.images[c].chunks_mut(width) {
            row.reverse();
        }
        true
    }
}

impl Dataset {
    /// Builds the batch of samples `indices` (indices into [`samples`](Self::samples)); `train` selects random
    /// crops (drawn from `rng`, one per camera per sample) over centre crops.
    pub fn batch<R: Rng + ?Sized>(&self, indices: &[usize], rng: &mut R, train: bool) -> Batch {
        let side = self.side;
        let (b, to, tp) = (indices.len(), self.config.obs_horizon, self.config.pred_horizon);
        let (p, a) = (side.proprio_dim(), side.action_dim());
        let (px, crop) = (self.image_side, self.crop_side());
        let cameras = side.cameras().to_vec();
        let mut images: Vec<Vec<f32>> = cameras.iter().map(|_| Vec::with_capacity(b * to * 3 * crop * crop)).collect();
        let mut proprio = Vec::with_capacity(b * to * p);
        let mut actions = Vec::with_capacity(b * tp * a);
        let mut latent = self.latent_dim.map(|l| Vec::with_capacity(b * to * l));
        let mut latent_mask = Vec::with_capacity(b);
        for &i in indices {
            let episode = &self.episodes[self.samples[i].episode];
            let (obs, act) = self.sample_ticks(i);
            for (c, out) in images.iter_mut().enumerate() {
                let origin = crop_origin(rng, px, crop, train);
                for &k in &obs {
                    crop_to_chw(&episode.images[c][k], px, origin, crop, out);
                }
            }
            for &k in &obs {
                proprio.extend_from_slice(episode.proprio_at(k));
            }
            for &k in &act {
                actions.extend_from_slice(episode.action_at(k));
            }
            if let (Some(out), Some(l)) = (latent.as_mut(), self.latent_dim) {
                for &k in &obs {
                    match episode.latent_at(k) {
                        Some(z) => out.extend_from_slice(z),
                        None => out.extend(std::iter::repeat_n(0.0, l)),
                    }
                }
            }
            latent_mask.push(if episode.latent.is_some() { 1.0 } else { 0.0 });
        }
        if b > 0 {
            self.stats.proprio.normalize(&mut proprio);
            self.stats.action.normalize(&mut actions);
        }
        Batch {
            batch_size: b,
            obs_horizon: to,
            pred_horizon: tp,
            cameras,
            image_shape: [b, to, 3, crop, crop],
            images,
            proprio_shape: [b, to, p],
            proprio,
            latent_shape: self.latent_dim.map(|l| [b, to, l]),
            latent,
            latent_mask,
            action_shape: [b, tp, a],
            actions,
        }
    }
}
