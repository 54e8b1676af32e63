//! The transformer encoder both CLIP towers share: pre-norm layers of self-attention and an MLP.
//!
//! Hidden states stay 2-D `[B*S, D]` between layers so every linear is one plain matmul (candle's 3-D
//! broadcast matmul is slower). Linears add their bias (and the residual) inside the gemm and attention works
//! on strided views of the fused qkv projection (`falcon_kernels::{linear, self_attention}`).

use candle_core::{Result, Tensor};
use candle_nn::{Init, VarBuilder};
use falcon_kernels::nn::LayerNorm;

use crate::config::{Activation, EncoderConfig};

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
        self.forward_with_residual(x, None)
    }

    /// `x W^T + b + residual` (the transformer's skip connection folded into the matmul's output).
    pub fn forward_with_residual(&self, x: &Tensor, residual: Option<&Tensor>) -> Result<Tensor> {
        let dims = x.dims().to_vec();
        let d_in = *dims.last().unwrap_or(&0);
        let x2 = if dims.len() == 2 { x.clone() } else { x.reshape(((), d_in))? };
        let residual = match residual {
            Some(r) => Some(r.reshape((x2.dim(0)?, self.weight_t.dim(1)?))?),
            None => None,
        };
        let y = falcon_kernels::linear(&x2, &self.weight_t, self.bias.as_ref(), residual.as_ref())?;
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
            // Fused into fc1's gemm: applied to each thread's output columns while they are in cache.
            Activation::QuickGelu => falcon_kernels::linear_quick_gelu(x, &self.fc1.weight_t, self.fc1.bias.as_ref())?,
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
        use candle_core::Module;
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
