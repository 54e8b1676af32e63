//! The trainable adapter of paper Sec. IV-D.2: per-view projectors of the frozen CLIP image features, an MLP
//! over proprioception, a projector of the instruction's CLIP text embedding, fused by a shallow pre-norm
//! Transformer encoder over those five tokens into the global embedding `h_t` (512).
//!
//! Built from composed candle ops (autograd through all of it: the diffusion and contrastive losses train it).
//! Variable names: `views.{i}`, `proprio.{fc1,fc2}`, `instruction`, `token_type`, `layers.{i}.*`, `norm`, `out`.

use candle_core::{Module, Result, Tensor, D};
use candle_nn::{linear, Init, Linear, VarBuilder};

use super::config::{AdapterConfig, PROPRIO_DIM, VIEWS};

/// LayerNorm as composed ops (differentiable; the inputs here are a few hundred rows).
#[derive(Debug, Clone)]
struct Norm {
    weight: Tensor,
    bias: Tensor,
}

impl Norm {
    fn new(vb: VarBuilder, dim: usize) -> Result<Self> {
        Ok(Self {
            weight: vb.get_with_hints(dim, "weight", Init::Const(1.0))?,
            bias: vb.get_with_hints(dim, "bias", Init::Const(0.0))?,
        })
    }

    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let mean = x.mean_keepdim(D::Minus1)?;
        let centred = x.broadcast_sub(&mean)?;
        let var = centred.sqr()?.mean_keepdim(D::Minus1)?;
        let x = centred.broadcast_div(&(var + 1e-5)?.sqrt()?)?;
        x.broadcast_mul(&self.weight)?.broadcast_add(&self.bias)
    }
}

/// One pre-norm encoder layer: `x + MHA(LN(x))`, then `x + FF(LN(x))` with GELU.
#[derive(Debug, Clone)]
struct Layer {
    norm1: Norm,
    qkv: Linear,
    attn_out: Linear,
    norm2: Norm,
    ff1: Linear,
    ff2: Linear,
    heads: usize,
}

impl Layer {
    fn new(vb: VarBuilder, cfg: &AdapterConfig) -> Result<Self> {
        let d = cfg.d_model;
        Ok(Self {
            norm1: Norm::new(vb.pp("norm1"), d)?,
            qkv: linear(d, 3 * d, vb.pp("qkv"))?,
            attn_out: linear(d, d, vb.pp("attn_out"))?,
            norm2: Norm::new(vb.pp("norm2"), d)?,
            ff1: linear(d, cfg.ff_dim, vb.pp("ff1"))?,
            ff2: linear(cfg.ff_dim, d, vb.pp("ff2"))?,
            heads: cfg.heads,
        })
    }

    /// `x [B, T, D]`.
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let (b, t, d) = x.dims3()?;
        let dh = d / self.heads;
        let qkv = self.qkv.forward(&self.norm1.forward(x)?)?.reshape((b, t, 3, self.heads, dh))?;
        let part = |i: usize| qkv.narrow(2, i, 1)?.squeeze(2)?.transpose(1, 2)?.contiguous(); // [B, H, T, dh]
        let (q, k, v) = (part(0)?, part(1)?, part(2)?);
        let scores = (q.matmul(&k.transpose(2, 3)?.contiguous()?)? * (dh as f64).powf(-0.5))?;
        let attn = candle_nn::ops::softmax(&scores, D::Minus1)?;
        let ctx = attn.matmul(&v)?.transpose(1, 2)?.reshape((b, t, d))?;
        let x = (x + self.attn_out.forward(&ctx)?)?;
        let ff = self.ff2.forward(&self.ff1.forward(&self.norm2.forward(&x)?)?.gelu_erf()?)?;
        x + ff
    }
}

/// `h_t = Adapter(CLIP image features of each view, proprioception, CLIP text embedding of the instruction)`.
#[derive(Debug, Clone)]
pub struct Adapter {
    views: Vec<Linear>,
    proprio_fc1: Linear,
    proprio_fc2: Linear,
    instruction: Linear,
    token_type: Tensor,
    layers: Vec<Layer>,
    norm: Norm,
    out: Linear,
    cfg: AdapterConfig,
}

/// Tokens per observation: one per view, proprioception, instruction.
pub const TOKENS: usize = VIEWS.len() + 2;

impl Adapter {
    pub fn new(vb: VarBuilder, cfg: &AdapterConfig) -> Result<Self> {
        let (p, d) = (cfg.clip_dim, cfg.d_model);
        let views = (0..VIEWS.len()).map(|i| linear(p, d, vb.pp("views").pp(i))).collect::<Result<_>>()?;
        let layers = (0..cfg.layers).map(|i| Layer::new(vb.pp("layers").pp(i), cfg)).collect::<Result<_>>()?;
        Ok(Self {
            views,
            proprio_fc1: linear(PROPRIO_DIM, cfg.proprio_hidden, vb.pp("proprio").pp("fc1"))?,
            proprio_fc2: linear(cfg.proprio_hidden, d, vb.pp("proprio").pp("fc2"))?,
            instruction: linear(p, d, vb.pp("instruction"))?,
            token_type: vb.get_with_hints((TOKENS, d), "token_type", Init::Randn { mean: 0.0, stdev: 0.02 })?,
            layers,
            norm: Norm::new(vb.pp("norm"), d)?,
            out: linear(d, cfg.h_dim, vb.pp("out"))?,
            cfg: cfg.clone(),
        })
    }

    pub fn config(&self) -> &AdapterConfig {
        &self.cfg
    }

    /// `view_features [N, 3, clip_dim]` (unit CLIP image embeddings of wrist, body, head), `proprio [N, 18]`
    /// (normalised), `instruction [clip_dim]` (unit CLIP text embedding) -> `h [N, 512]`.
    pub fn forward(&self, view_features: &Tensor, proprio: &Tensor, instruction: &Tensor) -> Result<Tensor> {
        let (n, v, p) = view_features.dims3()?;
        if v != VIEWS.len() || p != self.cfg.clip_dim {
            candle_core::bail!(
                "adapter: view features are [{n}, {v}, {p}], expected [N, {}, {}]",
                VIEWS.len(),
                self.cfg.clip_dim
            );
        }
        let mut tokens = Vec::with_capacity(TOKENS);
        for (i, proj) in self.views.iter().enumerate() {
            tokens.push(proj.forward(&view_features.narrow(1, i, 1)?.squeeze(1)?)?);
        }
        tokens.push(self.proprio_fc2.forward(&self.proprio_fc1.forward(proprio)?.gelu_erf()?)?);
        let instr = self.instruction.forward(&instruction.unsqueeze(0)?)?; // [1, D]
        tokens.push(instr.broadcast_as((n, self.cfg.d_model))?.contiguous()?);
        let mut x = Tensor::stack(&tokens, 1)?.broadcast_add(&self.token_type)?; // [N, T, D]
        for layer in &self.layers {
            x = layer.forward(&x)?;
        }
        self.out.forward(&self.norm.forward(&x)?.mean(1)?)
    }
}
