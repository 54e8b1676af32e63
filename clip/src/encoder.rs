//! The transformer encoder both CLIP towers share: pre-norm layers of self-attention and an MLP.
//!
//! Hidden states stay 2-D `[B*S, D]` between layers so every linear is one plain matmul (candle's 3-D
//! broadcast matmul is slower). Linears add their bias (and the residual) inside the gemm and attention works
//! on strided views of the fused qkv projection (`falcon_kernels::{linear, self_attention}`).

use candle_core::{Module, Result, Tensor};
use candle_nn::VarBuilder;
use falcon_kernels::nn::{LayerNorm, Linear};

use crate::config::{Activation, EncoderConfig};

/// Multi-head self-attention with q, k and v fused into one `[3D, D]` linear (one matmul instead of three)
/// and the `head_dim^-0.5` scale folded into the q rows.
#[derive(Debug, Clone)]
pub struct Attention {
    qkv: Linear,
    out_proj: Linear,
    heads: usize,
}

impl Attention {
    pub fn new(vb: VarBuilder, cfg: &EncoderConfig) -> Result<Self> {
        let d = cfg.hidden_size;
        let heads = cfg.num_attention_heads;
        let head_dim = d / heads;
        let scale = (head_dim as f64).powf(-0.5);
        let part = |name: &str| -> Result<(Tensor, Tensor)> {
            let (w, b) = Linear::load_parts(vb.pp(name), d, d, true)?;
            Ok((w, b.expect("q/k/v are loaded with biases")))
        };
        let ((q, qb), (k, kb), (v, vb_)) = (part("q_proj")?, part("k_proj")?, part("v_proj")?);
        let weight = Tensor::cat(&[(q * scale)?, k, v], 0)?;
        let b = Tensor::cat(&[(qb * scale)?, kb, vb_], 0)?;
        let out_proj = Linear::new(vb.pp("out_proj"), d, d, true)?;
        Ok(Self { qkv: Linear::from_parts(weight, Some(b))?, out_proj, heads })
    }

    /// `x [B*S, D]`, `mask` `[S, S]` added to the scores (the text tower's causal mask), `residual [B*S, D]`
    /// added to the output -> `[B*S, D]`.
    pub fn forward(&self, x: &Tensor, b: usize, s: usize, mask: Option<&Tensor>, residual: &Tensor) -> Result<Tensor> {
        let ctx = falcon_kernels::self_attention(&self.qkv.forward(x)?, b, s, self.heads, mask)?;
        self.out_proj.forward_with_residual(&ctx, Some(residual))
    }
}

#[derive(Debug, Clone)]
pub struct Mlp {
    fc1: Linear,
    fc2: Linear,
    act: Activation,
}

impl Mlp {
    pub fn new(vb: VarBuilder, cfg: &EncoderConfig) -> Result<Self> {
        let fc1 = Linear::new(vb.pp("fc1"), cfg.hidden_size, cfg.intermediate_size, true)?;
        let fc2 = Linear::new(vb.pp("fc2"), cfg.intermediate_size, cfg.hidden_size, true)?;
        Ok(Self { fc1, fc2, act: cfg.hidden_act })
    }

    /// `fc2(act(fc1(x))) + residual`, `x` `[B*S, D]`.
    pub fn forward(&self, x: &Tensor, residual: &Tensor) -> Result<Tensor> {
        let h = match self.act {
            // Fused into fc1's product: applied to each thread's output columns while they are in cache.
            Activation::QuickGelu => self.fc1.forward_quick_gelu(x)?,
            Activation::Gelu => falcon_kernels::gelu(&self.fc1.forward(x)?)?,
        };
        self.fc2.forward_with_residual(&h, Some(residual))
    }
}

#[derive(Debug, Clone)]
pub struct EncoderLayer {
    layer_norm1: LayerNorm,
    self_attn: Attention,
    layer_norm2: LayerNorm,
    mlp: Mlp,
}

impl EncoderLayer {
    pub fn new(vb: VarBuilder, cfg: &EncoderConfig) -> Result<Self> {
        Ok(Self {
            layer_norm1: LayerNorm::new(vb.pp("layer_norm1"), cfg.hidden_size, cfg.layer_norm_eps)?,
            self_attn: Attention::new(vb.pp("self_attn"), cfg)?,
            layer_norm2: LayerNorm::new(vb.pp("layer_norm2"), cfg.hidden_size, cfg.layer_norm_eps)?,
            mlp: Mlp::new(vb.pp("mlp"), cfg)?,
        })
    }

    pub fn forward(&self, x: &Tensor, b: usize, s: usize, mask: Option<&Tensor>) -> Result<Tensor> {
        let x = self.self_attn.forward(&self.layer_norm1.forward(x)?, b, s, mask, x)?;
        self.mlp.forward(&self.layer_norm2.forward(&x)?, &x)
    }
}

/// `encoder.layers.{i}`.
#[derive(Debug, Clone)]
pub struct Encoder {
    layers: Vec<EncoderLayer>,
}

impl Encoder {
    pub fn new(vb: VarBuilder, cfg: &EncoderConfig) -> Result<Self> {
        let vb = vb.pp("layers");
        let layers = (0..cfg.num_hidden_layers).map(|i| EncoderLayer::new(vb.pp(i), cfg)).collect::<Result<_>>()?;
        Ok(Self { layers })
    }

    /// `x [B*S, D]` -> `[B*S, D]`.
    pub fn forward(&self, x: &Tensor, b: usize, s: usize, mask: Option<&Tensor>) -> Result<Tensor> {
        let mut x = x.clone();
        for layer in &self.layers {
            x = layer.forward(&x, b, s, mask)?;
        }
        Ok(x)
    }
}
