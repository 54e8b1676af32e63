//! The transformer encoder both CLIP towers share: pre-norm layers of self-attention and an MLP.
//!
//! Hidden states stay 2-D `[B*S, D]` between layers so every linear is one plain matmul (candle's 3-D
//! broadcast matmul is slower); only attention reshapes to `[B*heads, S, head_dim]` for its batched matmuls.

use candle_core::{Result, Tensor};
use candle_nn::{Init, VarBuilder};
use falcon_kernels::nn::LayerNorm;
use falcon_kernels::profile;

use crate::config::{Activation, EncoderConfig};

fn record_matmul(lhs: &Tensor, rhs: &Tensor) {
    profile::record("matmul", &[lhs.dims(), rhs.dims()], &[]);
}

/// `y = x W^T + b` over the last axis, `W` `[out, in]` as PyTorch stores it.
#[derive(Debug, Clone)]
pub struct Linear {
    /// `W^T`, `[in, out]`, contiguous: candle's matmul against a transposed view is up to 2x slower
    /// (`kernels/examples/matmul_layout.rs`). The model is frozen, so the copy is made once at load.
    weight_t: Tensor,
    bias: Option<Tensor>,
}

impl Linear {
    /// Loads `weight` (and `bias`); PyTorch's default initialisation when the builder creates variables.
    pub fn new(vb: VarBuilder, d_in: usize, d_out: usize, bias: bool) -> Result<Self> {
        let bound = 1.0 / (d_in as f64).sqrt();
        let init = Init::Uniform { lo: -bound, up: bound };
        let weight = vb.get_with_hints((d_out, d_in), "weight", init)?;
        let bias = if bias { Some(vb.get_with_hints(d_out, "bias", init)?) } else { None };
        Self::from_parts(weight, bias)
    }

    /// From a `[out, in]` weight (PyTorch's layout).
    pub fn from_parts(weight: Tensor, bias: Option<Tensor>) -> Result<Self> {
        Ok(Self { weight_t: weight.t()?.contiguous()?, bias })
    }

    /// The weight in PyTorch's `[out, in]` layout (a view).
    pub fn weight(&self) -> Result<Tensor> {
        Ok(self.weight_t.t()?)
    }

    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let dims = x.dims().to_vec();
        let d_in = *dims.last().unwrap_or(&0);
        let x2 = if dims.len() == 2 { x.clone() } else { x.reshape(((), d_in))? };
        record_matmul(&x2, &self.weight_t);
        let y = x2.matmul(&self.weight_t)?;
        let y = match &self.bias {
            Some(b) => y.broadcast_add(b)?,
            None => y,
        };
        if dims.len() == 2 {
            Ok(y)
        } else {
            let mut out = dims;
            *out.last_mut().unwrap() = y.dim(1)?;
            y.reshape(out)
        }
    }
}

/// Multi-head self-attention with q, k and v fused into one `[3D, D]` linear (one matmul instead of three)
/// and the `head_dim^-0.5` scale folded into the q rows.
#[derive(Debug, Clone)]
pub struct Attention {
    qkv: Linear,
    out_proj: Linear,
    heads: usize,
    head_dim: usize,
}

impl Attention {
    pub fn new(vb: VarBuilder, cfg: &EncoderConfig) -> Result<Self> {
        let d = cfg.hidden_size;
        let heads = cfg.num_attention_heads;
        let head_dim = d / heads;
        let scale = (head_dim as f64).powf(-0.5);
        let q = Linear::new(vb.pp("q_proj"), d, d, true)?;
        let k = Linear::new(vb.pp("k_proj"), d, d, true)?;
        let v = Linear::new(vb.pp("v_proj"), d, d, true)?;
        let bias = |l: &Linear| l.bias.clone().expect("q/k/v have biases");
        let weight = Tensor::cat(&[(q.weight()? * scale)?, k.weight()?, v.weight()?], 0)?;
        let b = Tensor::cat(&[(bias(&q) * scale)?, bias(&k), bias(&v)], 0)?;
        let out_proj = Linear::new(vb.pp("out_proj"), d, d, true)?;
        Ok(Self { qkv: Linear::from_parts(weight, Some(b))?, out_proj, heads, head_dim })
    }

    /// `x [B*S, D]`, `mask` `[S, S]` added to the scores (the text tower's causal mask) -> `[B*S, D]`.
    pub fn forward(&self, x: &Tensor, b: usize, s: usize, mask: Option<&Tensor>) -> Result<Tensor> {
        let (h, dh) = (self.heads, self.head_dim);
        // [B*S, 3D] -> [3, B, H, S, dh] in one copy, then q, k, v are contiguous [B*H, S, dh] slices.
        let qkv = self.qkv.forward(x)?.reshape((b, s, 3, h, dh))?.permute((2, 0, 3, 1, 4))?.contiguous()?;
        let q = qkv.get(0)?.reshape((b * h, s, dh))?;
        let k_t = qkv.get(1)?.reshape((b * h, s, dh))?.t()?;
        let v = qkv.get(2)?.reshape((b * h, s, dh))?;
        record_matmul(&q, &k_t);
        let scores = q.matmul(&k_t)?;
        let scores = match mask {
            Some(m) => scores.broadcast_add(m)?,
            None => scores,
        };
        let probs = falcon_kernels::softmax_last_dim(&scores)?;
        record_matmul(&probs, &v);
        let ctx = probs.matmul(&v)?; // [B*H, S, dh]
        let ctx = ctx.reshape((b, h, s, dh))?.transpose(1, 2)?.reshape((b * s, h * dh))?;
        self.out_proj.forward(&ctx)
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

    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let h = self.fc1.forward(x)?;
        let h = match self.act {
            Activation::QuickGelu => falcon_kernels::quick_gelu(&h)?,
            Activation::Gelu => falcon_kernels::gelu(&h)?,
        };
        self.fc2.forward(&h)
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
        use candle_core::Module;
        let x = (x + self.self_attn.forward(&self.layer_norm1.forward(x)?, b, s, mask)?)?;
        &x + self.mlp.forward(&self.layer_norm2.forward(&x)?)?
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
