//! The CLIP vision transformer (`vision_model.*`): patch embedding, class token, learned positions,
//! `pre_layrnorm`, the encoder, and `post_layernorm` on the class token.

use candle_core::{bail, Module, Result, Tensor};
use candle_nn::{Init, VarBuilder};
use falcon_kernels::nn::{LayerNorm, Linear};

use crate::config::ClipVisionConfig;
use crate::encoder::Encoder;

/// What the vision tower returns (HF `CLIPVisionModel` outputs).
#[derive(Debug, Clone)]
pub struct VisionOutput {
    /// Encoder output for every token, class token first: `[B, 1 + patches, D]` (before `post_layernorm`).
    pub last_hidden_state: Tensor,
    /// `post_layernorm` of the class token: `[B, D]`.
    pub pooled: Tensor,
}

#[derive(Debug, Clone)]
pub struct ClipVisionTransformer {
    /// The stride-32 32x32 convolution as a linear over flattened patches (`[D, C*P*P]`): frozen weights are
    /// then packed like the encoder's (the convolution path took 6.8 ms of a 3-view forward, this 4-5 ms).
    patch_embedding: Linear,
    class_embedding: Tensor,
    position_embedding: Tensor,
    pre_layrnorm: LayerNorm,
    encoder: Encoder,
    post_layernorm: LayerNorm,
    cfg: ClipVisionConfig,
}

impl ClipVisionTransformer {
    /// `vb` at `vision_model`.
    pub fn new(vb: VarBuilder, cfg: &ClipVisionConfig) -> Result<Self> {
        let d = cfg.encoder.hidden_size;
        let eps = cfg.encoder.layer_norm_eps;
        let emb = vb.pp("embeddings");
        let p = cfg.patch_size;
        let c = cfg.num_channels;
        let bound = 1.0 / ((c * p * p) as f64).sqrt();
        let conv_weight = emb.pp("patch_embedding").get_with_hints(
            (d, c, p, p),
            "weight",
            Init::Uniform { lo: -bound, up: bound },
        )?;
        let patch_embedding = Linear::from_parts(conv_weight.reshape((d, c * p * p))?, None)?;
        let std = (d as f64).powf(-0.5);
        let class_embedding = emb.get_with_hints(d, "class_embedding", Init::Randn { mean: 0.0, stdev: std })?;
        let position_embedding = emb.pp("position_embedding").get_with_hints(
            (cfg.num_positions(), d),
            "weight",
            Init::Randn { mean: 0.0, stdev: 0.02 },
        )?;
        Ok(Self {
            patch_embedding,
            class_embedding,
            position_embedding,
            pre_layrnorm: LayerNorm::new(vb.pp("pre_layrnorm"), d, eps)?,
            encoder: Encoder::new(vb.pp("encoder"), &cfg.encoder)?,
            post_layernorm: LayerNorm::new(vb.pp("post_layernorm"), d, eps)?,
            cfg: cfg.clone(),
        })
    }

    /// `pixels [B, C, S, S]`, already normalised (see [`crate::preprocess`]).
    pub fn forward(&self, pixels: &Tensor) -> Result<VisionOutput> {
        let (b, c, h, w) = pixels.dims4()?;
        let size = self.cfg.image_size;
        if c != self.cfg.num_channels || h != size || w != size {
            // The position embeddings are learned for one grid, so other sizes are refused, not interpolated.
            bail!(
                "CLIP vision: expected pixels [B, {}, {size}, {size}], got {:?}",
                self.cfg.num_channels,
                pixels.dims()
            );
        }
        let d = self.cfg.encoder.hidden_size;
        let s = self.cfg.num_positions();
        let (p, grid) = (self.cfg.patch_size, size / self.cfg.patch_size);
        // [B, C, gy, p, gx, p] -> [B, gy, gx, C, p, p]: one row per patch, in the conv weight's (c, y, x) order.
        let rows = pixels.reshape((b, c, grid, p, grid, p))?.permute((0, 2, 4, 1, 3, 5))?.contiguous()?;
        let patches = self.patch_embedding.forward(&rows.reshape((b * grid * grid, c * p * p))?)?;
        let patches = patches.reshape((b, grid * grid, d))?;
        let cls = self.class_embedding.reshape((1, 1, d))?.expand((b, 1, d))?;
        let x = Tensor::cat(&[cls, patches], 1)?.broadcast_add(&self.position_embedding)?;
        let x = self.pre_layrnorm.forward(&x.reshape((b * s, d))?)?;
        let x = self.encoder.forward(&x, b, s, None)?.reshape((b, s, d))?;
        let pooled = self.post_layernorm.forward(&x.narrow(1, 0, 1)?.squeeze(1)?)?;
        Ok(VisionOutput { last_hidden_state: x, pooled })
    }
}
