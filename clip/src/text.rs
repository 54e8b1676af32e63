//! The CLIP text transformer (`text_model.*`): token + position embeddings, causal self-attention encoder,
//! `final_layer_norm`, pooled at the end-of-text token.
//!
//! It takes token ids ([`crate::ClipTokenizer`] makes them from text). The pooled token is the position of the
//! largest id in each row, which is `<|endoftext|>` (49407) for the OpenAI vocabulary, as HF does for these
//! checkpoints.

use candle_core::{bail, DType, Device, Module, Result, Tensor, D};
use candle_nn::{Init, VarBuilder};
use falcon_kernels::nn::LayerNorm;

use crate::config::ClipTextConfig;
use crate::encoder::Encoder;

/// What the text tower returns (HF `CLIPTextModel` outputs).
#[derive(Debug, Clone)]
pub struct TextOutput {
    /// `final_layer_norm` of every token: `[B, L, D]`.
    pub last_hidden_state: Tensor,
    /// The end-of-text token's row: `[B, D]`.
    pub pooled: Tensor,
}

#[derive(Debug, Clone)]
pub struct ClipTextTransformer {
    token_embedding: Tensor,
    position_embedding: Tensor,
    encoder: Encoder,
    final_layer_norm: LayerNorm,
    cfg: ClipTextConfig,
}

/// `[L, L]`, 0 on and below the diagonal, `f32::MIN` above (finite, so an approximate fused `exp` sees no
/// `-inf`; what candle-transformers uses too).
fn causal_mask(l: usize, device: &Device) -> Result<Tensor> {
    let mask: Vec<f32> = (0..l).flat_map(|i| (0..l).map(move |j| if j > i { f32::MIN } else { 0.0 })).collect();
    Tensor::from_vec(mask, (l, l), device)
}

impl ClipTextTransformer {
    /// `vb` at `text_model`.
    pub fn new(vb: VarBuilder, cfg: &ClipTextConfig) -> Result<Self> {
        let d = cfg.encoder.hidden_size;
        let emb = vb.pp("embeddings");
        let init = Init::Randn { mean: 0.0, stdev: 0.02 };
        let token_embedding = emb.pp("token_embedding").get_with_hints((cfg.vocab_size, d), "weight", init)?;
        let position_embedding =
            emb.pp("position_embedding").get_with_hints((cfg.max_position_embeddings, d), "weight", init)?;
        Ok(Self {
            token_embedding,
            position_embedding,
            encoder: Encoder::new(vb.pp("encoder"), &cfg.encoder)?,
            final_layer_norm: LayerNorm::new(vb.pp("final_layer_norm"), d, cfg.encoder.layer_norm_eps)?,
            cfg: cfg.clone(),
        })
    }

    /// `ids [B, L]` (u32, or any integer type), `L <= max_position_embeddings`.
    pub fn forward(&self, ids: &Tensor) -> Result<TextOutput> {
        let (b, l) = ids.dims2()?;
        if l == 0 || l > self.cfg.max_position_embeddings {
            bail!("CLIP text: sequence length {l} is not in 1..={}", self.cfg.max_position_embeddings);
        }
        let ids = ids.to_dtype(DType::U32)?;
        let flat: Vec<u32> = ids.flatten_all()?.to_vec1()?;
        if let Some(bad) = flat.iter().find(|&&t| t as usize >= self.cfg.vocab_size) {
            bail!("CLIP text: token id {bad} is outside the vocabulary of {}", self.cfg.vocab_size);
        }
        let d = self.cfg.encoder.hidden_size;
        let x = self.token_embedding.index_select(&ids.flatten_all()?, 0)?.reshape((b, l, d))?;
        let x = x.broadcast_add(&self.position_embedding.narrow(0, 0, l)?)?.reshape((b * l, d))?;
        let mask = causal_mask(l, ids.device())?;
        let x = self.encoder.forward(&x, b, l, Some(&mask))?;
        let x = self.final_layer_norm.forward(&x)?;
        // Pool at the argmax id of each row: rows `i * L + argmax_i` of the flat `[B*L, D]` states.
        let eos: Vec<u32> = ids.argmax(D::Minus1)?.to_vec1()?;
        let rows: Vec<u32> = eos.iter().enumerate().map(|(i, &j)| (i * l) as u32 + j).collect();
        let pooled = x.index_select(&Tensor::new(rows, ids.device())?, 0)?;
        Ok(TextOutput { last_hidden_state: x.reshape((b, l, d))?, pooled })
    }
}
