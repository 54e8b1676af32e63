//! Policy configuration: sizes of the encoders and the U-Net, horizons and the diffusion schedule.

use serde::{Deserialize, Serialize};

/// A configuration field that failed validation, and why.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("invalid policy config: `{field}`: {reason}")]
pub struct ConfigError {
    /// Dotted path of the offending field, e.g. `unet.down_dims`.
    pub field: String,
    pub reason: String,
}

fn bad(field: impl Into<String>, reason: impl Into<String>) -> ConfigError {
    ConfigError { field: field.into(), reason: reason.into() }
}

/// One camera stream fed to the policy. Images arrive `image_side x image_side` and are cropped to
/// `crop_side x crop_side` (random crop in training when `vision.random_crop`, centre crop otherwise).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraConfig {
    pub name: String,
    pub image_side: usize,
    pub crop_side: usize,
}

impl CameraConfig {
    pub fn new(name: &str, image_side: usize, crop_side: usize) -> Self {
        Self { name: name.to_string(), image_side, crop_side }
    }
}

/// How the last feature map of the image encoder becomes a vector.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum VisionPooling {
    /// 1x1 conv to `num_keypoints` maps, softmax over space, expected (x, y) per map.
    SpatialSoftmax,
    /// Global average pooling of the last feature map.
    Average,
}

/// Per-camera ResNet-style encoder (GroupNorm, no BatchNorm).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct VisionConfig {
    /// Channels of the stride-2 stem followed by one stride-2 residual block per further entry.
    pub channels: Vec<usize>,
    /// GroupNorm groups in the encoder; must divide every entry of `channels`.
    pub n_groups: usize,
    pub pooling: VisionPooling,
    /// Keypoints of the spatial softmax (ignored with `average` pooling).
    pub num_keypoints: usize,
    /// Output features per camera and observation step.
    pub feature_dim: usize,
    /// Random crop during training (centre crop at inference).
    pub random_crop: bool,
}

impl Default for VisionConfig {
    fn default() -> Self {
        Self {
            channels: vec![16, 32, 64, 128],
            n_groups: 8,
            pooling: VisionPooling::SpatialSoftmax,
            num_keypoints: 32,
            feature_dim: 64,
            random_crop: true,
        }
    }
}

/// Conditional 1-D temporal U-Net sizes.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct UnetConfig {
    /// Channels per resolution level; the horizon is halved between levels.
    pub down_dims: Vec<usize>,
    pub kernel_size: usize,
    pub n_groups: usize,
    pub diffusion_step_embed_dim: usize,
}

impl Default for UnetConfig {
    fn default() -> Self {
        Self { down_dims: vec![64, 128, 256], kernel_size: 5, n_groups: 8, diffusion_step_embed_dim: 128 }
    }
}

/// EMA of the weights (diffusers' `EMAModel` warm-up: `decay = 1 - (1 + step / inv_gamma)^-power`,
/// clamped to `[min_decay, max_decay]`; set `power = 0` for a fixed `max_decay`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EmaConfig {
    pub max_decay: f64,
    pub min_decay: f64,
    pub inv_gamma: f64,
    pub power: f64,
    pub update_after_step: usize,
}

impl Default for EmaConfig {
    fn default() -> Self {
        Self { max_decay: 0.9999, min_decay: 0.0, inv_gamma: 1.0, power: 0.75, update_after_step: 0 }
    }
}

/// Everything that fixes the shapes of a [`super::DiffusionPolicy`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PolicyConfig {
    pub action_dim: usize,
    pub proprio_dim: usize,
    /// Width of the proprio MLP output per observation step.
    pub proprio_embed_dim: usize,
    /// Camera streams, in the order `images` are passed to the policy. May be empty (state-only policy).
    pub cameras: Vec<CameraConfig>,
    pub obs_horizon: usize,
    pub pred_horizon: usize,
    pub n_action_steps: usize,
    /// Width of `z_t` (`512 + K + 1`), or 0 for a policy without `z_t`.
    pub latent_dim: usize,
    /// `z_t` is projected to this width per observation step before conditioning.
    pub latent_embed_dim: usize,
    pub unet: UnetConfig,
    pub vision: VisionConfig,
    pub num_train_timesteps: usize,
    pub num_inference_steps: usize,
    /// Clamp the predicted clean sample to `[-clip_sample_range, clip_sample_range]` in DDIM steps.
    pub clip_sample: bool,
    pub clip_sample_range: f64,
    pub ema: EmaConfig,
}

impl Default for PolicyConfig {
    fn default() -> Self {
        Self {
            action_dim: 10,
            proprio_dim: 10,
            proprio_embed_dim: 64,
            cameras: vec![CameraConfig::new("wrist", 64, 56), CameraConfig::new("head", 64, 56)],
            obs_horizon: 2,
            pred_horizon: 16,
            n_action_steps: 8,
            latent_dim: 0,
            latent_embed_dim: 64,
            unet: UnetConfig::default(),
            vision: VisionConfig::default(),
            num_train_timesteps: 100,
            num_inference_steps: 10,
            clip_sample: true,
            clip_sample_range: 1.0,
            ema: EmaConfig::default(),
        }
    }
}

/// The configuration the shipped checkpoints are trained with (sized for a 2-core CPU: see the README's
/// training figures). Side-specific fields are filled in from the data by `train::policy_config_for`.
pub fn shipped_config() -> PolicyConfig {
    // A narrower U-Net than Chi et al.'s (32-64-128 instead of 256-512-1024): the action spaces are 5-10
    // dimensional and smooth, the checkpoints stay under 10 MB, and the image encoders are where the training
    // time goes on a CPU.
    PolicyConfig {
        unet: UnetConfig { down_dims: vec![32, 64, 128], kernel_size: 5, n_groups: 8, diffusion_step_embed_dim: 64 },
        ..PolicyConfig::default()
    }
}

/// A policy of a few thousand parameters for tests and smoke runs (trains in seconds; learns nothing useful).
pub fn tiny_config() -> PolicyConfig {
    PolicyConfig {
        proprio_embed_dim: 8,
        unet: UnetConfig { down_dims: vec![16, 32], kernel_size: 3, n_groups: 4, diffusion_step_embed_dim: 16 },
        vision: VisionConfig {
            channels: vec![8, 8],
            n_groups: 4,
            pooling: VisionPooling::SpatialSoftmax,
            num_keypoints: 4,
            feature_dim: 8,
            random_crop: true,
        },
        ..PolicyConfig::default()
    }
}

impl PolicyConfig {
    /// Parse from JSON (unknown fields refused) and validate.
    pub fn from_json(text: &str) -> anyhow::Result<Self> {
        let cfg: PolicyConfig = serde_json::from_str(text)?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// Features per observation step: cameras, proprio and `z_t` embeddings.
    pub fn obs_feature_dim(&self) -> usize {
        let latent = if self.latent_dim > 0 { self.latent_embed_dim } else { 0 };
        self.cameras.len() * self.vision.feature_dim + self.proprio_embed_dim + latent
    }

    /// Width of the U-Net's global conditioning vector (features over the observation horizon).
    pub fn global_cond_dim(&self) -> usize {
        self.obs_horizon * self.obs_feature_dim()
    }

    pub fn validate(&self) -> Result<(), ConfigError> {
        let positive = |v: usize, f: &str| if v == 0 { Err(bad(f, "must be > 0")) } else { Ok(()) };
        positive(self.action_dim, "action_dim")?;
        positive(self.proprio_dim, "proprio_dim")?;
        positive(self.proprio_embed_dim, "proprio_embed_dim")?;
        positive(self.obs_horizon, "obs_horizon")?;
        positive(self.pred_horizon, "pred_horizon")?;
        positive(self.n_action_steps, "n_action_steps")?;
        if self.n_action_steps > self.pred_horizon {
            return Err(bad(
                "n_action_steps",
                format!("{} exceeds pred_horizon {}", self.n_action_steps, self.pred_horizon),
            ));
        }
        if self.obs_horizon > self.pred_horizon {
            return Err(bad("obs_horizon", format!("{} exceeds pred_horizon {}", self.obs_horizon, self.pred_horizon)));
        }
        if self.obs_horizon - 1 + self.n_action_steps > self.pred_horizon {
            return Err(bad(
                "n_action_steps",
                format!(
                    "obs_horizon - 1 + n_action_steps = {} exceeds pred_horizon {}",
                    self.obs_horizon - 1 + self.n_action_steps,
                    self.pred_horizon
                ),
            ));
        }
        if self.latent_dim > 0 {
            positive(self.latent_embed_dim, "latent_embed_dim")?;
        }
        for (i, cam) in self.cameras.iter().enumerate() {
            if cam.name.is_empty() {
                return Err(bad(format!("cameras[{i}].name"), "must not be empty"));
            }
            if self.cameras[..i].iter().any(|c| c.name == cam.name) {
                return Err(bad(format!("cameras[{i}].name"), format!("duplicate camera `{}`", cam.name)));
            }
            positive(cam.crop_side, &format!("cameras[{i}].crop_side"))?;
            if cam.crop_side > cam.image_side {
                return Err(bad(
                    format!("cameras[{i}].crop_side"),
                    format!("{} exceeds image_side {}", cam.crop_side, cam.image_side),
                ));
            }
        }
        let u = &self.unet;
        if u.down_dims.is_empty() {
            return Err(bad("unet.down_dims", "must not be empty"));
        }
        positive(u.n_groups, "unet.n_groups")?;
        if let Some(d) = u.down_dims.iter().find(|&&d| d == 0 || d % u.n_groups != 0) {
            return Err(bad(
                "unet.down_dims",
                format!("{d} is not a positive multiple of unet.n_groups {}", u.n_groups),
            ));
        }
        if u.kernel_size == 0 || u.kernel_size.is_multiple_of(2) {
            return Err(bad("unet.kernel_size", format!("{} must be odd", u.kernel_size)));
        }
        if u.diffusion_step_embed_dim < 4 || !u.diffusion_step_embed_dim.is_multiple_of(2) {
            return Err(bad("unet.diffusion_step_embed_dim", "must be even and >= 4"));
        }
        let factor = 1usize << (u.down_dims.len() - 1);
        if !self.pred_horizon.is_multiple_of(factor) {
            return Err(bad(
                "pred_horizon",
                format!("{} must be divisible by 2^(len(unet.down_dims) - 1) = {factor}", self.pred_horizon),
            ));
        }
        let v = &self.vision;
        if !self.cameras.is_empty() {
            if v.channels.is_empty() {
                return Err(bad("vision.channels", "must not be empty"));
            }
            positive(v.n_groups, "vision.n_groups")?;
            if let Some(c) = v.channels.iter().find(|&&c| c == 0 || c % v.n_groups != 0) {
                return Err(bad(
                    "vision.channels",
                    format!("{c} is not a positive multiple of vision.n_groups {}", v.n_groups),
                ));
            }
            positive(v.feature_dim, "vision.feature_dim")?;
            if v.pooling == VisionPooling::SpatialSoftmax {
                positive(v.num_keypoints, "vision.num_keypoints")?;
            }
        }
        positive(self.num_train_timesteps, "num_train_timesteps")?;
        if self.num_inference_steps == 0 || self.num_inference_steps > self.num_train_timesteps {
            return Err(bad(
                "num_inference_steps",
                format!("{} must be in 1..={}", self.num_inference_steps, self.num_train_timesteps),
            ));
        }
        if self.clip_sample_range.is_nan() || self.clip_sample_range <= 0.0 {
            return Err(bad("clip_sample_range", "must be > 0"));
        }
        let e = &self.ema;
        if !(0.0..=1.0).contains(&e.max_decay) {
            return Err(bad("ema.max_decay", "must be in [0, 1]"));
        }
        if !(0.0..=e.max_decay).contains(&e.min_decay) {
            return Err(bad("ema.min_decay", "must be in [0, ema.max_decay]"));
        }
        if e.inv_gamma.is_nan() || e.inv_gamma <= 0.0 {
            return Err(bad("ema.inv_gamma", "must be > 0"));
        }
        if e.power.is_nan() || e.power < 0.0 {
            return Err(bad("ema.power", "must be >= 0"));
        }
        Ok(())
    }
}
