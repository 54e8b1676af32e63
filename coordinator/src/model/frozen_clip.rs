//! The frozen CLIP as the coordinator uses it, in one place for the running coordinator and for training:
//! unit image embeddings of camera frames, `f_t` of a set of views, and unit text embeddings of prompts.

use std::path::Path;

use anyhow::{ensure, Context};
use candle_core::{Device, Tensor};
use falcon_clip::unit as unit_rows;
use falcon_clip::{ClipModel, ClipTokenizer};
use falcon_policy::checkpoint::sha256_hex;

pub struct FrozenClip {
    pub model: ClipModel,
    tokenizer: ClipTokenizer,
    /// SHA-256 of the folder's `model.safetensors`.
    pub weights_sha256: String,
}

impl FrozenClip {
    /// A Hugging Face style CLIP folder (`config.json` + `model.safetensors`).
    pub fn load(dir: &Path, device: &Device) -> anyhow::Result<Self> {
        let model = ClipModel::load(dir, device)?;
        let weights = dir.join("model.safetensors");
        let bytes = std::fs::read(&weights).with_context(|| format!("cannot read {}", weights.display()))?;
        Ok(Self { model, tokenizer: ClipTokenizer::new()?, weights_sha256: sha256_hex(&bytes) })
    }

    /// Width of the embeddings (`projection_dim`).
    pub fn dim(&self) -> usize {
        self.model.config().projection_dim
    }

    /// `exp(logit_scale)`: the scale CLIP's zero-shot classifier puts on cosines.
    pub fn logit_scale(&self) -> anyhow::Result<f32> {
        Ok(self.model.logit_scale().exp()?.to_dtype(candle_core::DType::F32)?.to_scalar::<f32>()?)
    }

    /// Unit image embeddings of RGB8 frames `(bytes, width, height)` -> `[N, P]`.
    pub fn image_embeddings(&self, frames: &[(&[u8], usize, usize)]) -> anyhow::Result<Tensor> {
        ensure!(!frames.is_empty(), "no frames to embed");
        let pixels =
            frames.iter().map(|(rgb, w, h)| self.model.preprocess(rgb, *w, *h)).collect::<anyhow::Result<Vec<_>>>()?;
        let features = self.model.image_features(&Tensor::stack(&pixels, 0)?)?;
        Ok(unit_rows(&features)?)
    }

    /// Unit text embeddings of `texts` -> one `Vec` of `P` floats each.
    pub fn text_embeddings(&self, texts: &[&str]) -> anyhow::Result<Vec<Vec<f32>>> {
        let features = self.model.encode_text(&self.tokenizer, texts)?;
        Ok(unit_rows(&features)?.to_vec2()?)
    }
}

/// `f_t` from the unit view embeddings `[N, V, P]`: the unit mean over the views -> `[N, P]`
/// (what `falcon_clip::scene_embedding` computes from pixels).
pub fn scene_embedding_of(views: &Tensor) -> candle_core::Result<Tensor> {
    unit_rows(&views.mean(1)?)
}
