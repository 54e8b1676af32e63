//! `CLIPModel`: both towers, their projections and `logit_scale`, loaded from a Hugging Face folder.

use std::path::Path;

use anyhow::{bail, Context};
use candle_core::{DType, Device, Result, Tensor};
use candle_nn::{Init, VarBuilder};

use crate::config::ClipConfig;
use crate::features::unit;
use crate::text::{ClipTextTransformer, TextOutput};
use crate::tokenizer::ClipTokenizer;
use crate::vision::{ClipVisionTransformer, VisionOutput};
use falcon_kernels::nn::Linear;

#[derive(Debug, Clone)]
pub struct ClipModel {
    config: ClipConfig,
    text_model: ClipTextTransformer,
    vision_model: ClipVisionTransformer,
    visual_projection: Linear,
    text_projection: Linear,
    logit_scale: Tensor,
    device: Device,
}

impl ClipModel {
    /// Builds from `vb` with HF `CLIPModel` variable names; with a `VarMap` builder it creates random weights.
    pub fn new(vb: VarBuilder, cfg: &ClipConfig) -> Result<Self> {
        let (dt, dv, p) = (cfg.text.encoder.hidden_size, cfg.vision.encoder.hidden_size, cfg.projection_dim);
        Ok(Self {
            text_model: ClipTextTransformer::new(vb.pp("text_model"), &cfg.text)?,
            vision_model: ClipVisionTransformer::new(vb.pp("vision_model"), &cfg.vision)?,
            visual_projection: Linear::new(vb.pp("visual_projection"), dv, p, false)?,
            text_projection: Linear::new(vb.pp("text_projection"), dt, p, false)?,
            logit_scale: vb.get_with_hints((), "logit_scale", Init::Const(cfg.logit_scale_init))?,
            config: cfg.clone(),
            device: vb.device().clone(),
        })
    }

    /// Loads a Hugging Face model folder: `config.json` and `model.safetensors` (any float dtype, f16 and bf16
    /// included, read as f32). [`crate::save::save_model_folder`] writes such a folder.
    pub fn load(dir: &Path, device: &Device) -> anyhow::Result<Self> {
        let config_path = dir.join("config.json");
        let weights_path = dir.join("model.safetensors");
        for path in [&config_path, &weights_path] {
            if !path.is_file() {
                bail!("CLIP model folder {}: missing {}", dir.display(), path.display());
            }
        }
        let text =
            std::fs::read_to_string(&config_path).with_context(|| format!("reading {}", config_path.display()))?;
        let cfg = ClipConfig::from_hf_json(&text).with_context(|| format!("parsing {}", config_path.display()))?;
        // SAFETY: the file is memory-mapped only while the tensors are copied out of it, and must not be
        // modified meanwhile (the usual contract of candle's mmaped safetensors).
        let vb = unsafe { VarBuilder::from_mmaped_safetensors(&[&weights_path], DType::F32, device) }
            .with_context(|| format!("reading {}", weights_path.display()))?;
        Self::new(vb, &cfg)
            .with_context(|| format!("loading {} with the sizes of {}", weights_path.display(), config_path.display()))
    }

    pub fn config(&self) -> &ClipConfig {
        &self.config
    }

    pub fn device(&self) -> &Device {
        &self.device
    }

    /// The vision tower's token states and pooled class token (before the projection).
    pub fn vision_outputs(&self, pixels: &Tensor) -> Result<VisionOutput> {
        self.vision_model.forward(pixels)
    }

    /// The text tower's token states and pooled end-of-text token (before the projection).
    pub fn text_outputs(&self, ids: &Tensor) -> Result<TextOutput> {
        self.text_model.forward(ids)
    }

    /// `pixels [B, 3, S, S]` normalised -> `[B, projection_dim]` (not L2-normalised, as HF).
    pub fn image_features(&self, pixels: &Tensor) -> Result<Tensor> {
        self.visual_projection.forward(&self.vision_outputs(pixels)?.pooled)
    }

    /// `ids [B, L]` -> `[B, projection_dim]` (not L2-normalised, as HF).
    pub fn text_features(&self, ids: &Tensor) -> Result<Tensor> {
        self.text_projection.forward(&self.text_outputs(ids)?.pooled)
    }

    /// Tokenizes `texts` at this model's context (`max_position_embeddings`) and returns their text features
    /// `[B, projection_dim]` (not L2-normalised). The model must have OpenAI's vocabulary.
    pub fn encode_text(&self, tok: &ClipTokenizer, texts: &[&str]) -> anyhow::Result<Tensor> {
        let vocab = self.config.text.vocab_size;
        if vocab < crate::tokenizer::VOCAB_SIZE {
            bail!("encode_text: the model's text_config.vocab_size {vocab} is smaller than OpenAI's 49408 tokens");
        }
        let ids = tok.encode_batch(texts, self.config.text.max_position_embeddings, &self.device)?;
        Ok(self.text_features(&ids)?)
    }

    /// The `logit_scale` parameter (a log scale: logits are `exp(logit_scale) * cos`).
    pub fn logit_scale(&self) -> &Tensor {
        &self.logit_scale
    }

    /// `exp(logit_scale) * cos(image_i, text_j)`: `[B_image, B_text]` (HF `logits_per_image`).
    pub fn logits_per_image(&self, image_features: &Tensor, text_features: &Tensor) -> Result<Tensor> {
        let cos = unit(image_features)?.matmul(&unit(text_features)?.t()?)?;
        cos.broadcast_mul(&self.logit_scale.exp()?)
    }

    /// [`crate::preprocess::preprocess`] at this model's image size, on its device: `[3, S, S]`.
    pub fn preprocess(&self, rgb8: &[u8], width: usize, height: usize) -> anyhow::Result<Tensor> {
        let t = crate::preprocess::preprocess(rgb8, width, height, self.config.vision.image_size)?;
        Ok(t.to_device(&self.device)?)
    }
}
