//! Layers over the kernels, loading the same variable names as `candle_nn` (`weight`, `bias`) so checkpoints
//! and Hugging Face weights load unchanged.

use candle_core::{self as candle, Module, Tensor};
use candle_nn::{Init, VarBuilder};

/// 1-D convolution with bias (`[C_out, C_in, K]` weight), PyTorch's default initialisation.
#[derive(Debug, Clone)]
pub struct Conv1d {
    weight: Tensor,
    bias: Option<Tensor>,
    padding: usize,
    stride: usize,
}

impl Conv1d {
    pub fn new(
        vb: VarBuilder,
        c_in: usize,
        c_out: usize,
        kernel: usize,
        padding: usize,
        stride: usize,
    ) -> candle::Result<Self> {
        let bound = 1.0 / ((c_in * kernel) as f64).sqrt();
        let init = Init::Uniform { lo: -bound, up: bound };
        let weight = vb.get_with_hints((c_out, c_in, kernel), "weight", init)?;
        let bias = Some(vb.get_with_hints(c_out, "bias", init)?);
        Ok(Self { weight, bias, padding, stride })
    }
}

impl Module for Conv1d {
    fn forward(&self, x: &Tensor) -> candle::Result<Tensor> {
        crate::conv::conv1d_with_bias(x, &self.weight, self.bias.as_ref(), self.padding, self.stride)
    }
}

/// 2-D convolution (`[C_out, C_in, K, K]` weight), optional bias, PyTorch's default initialisation.
#[derive(Debug, Clone)]
pub struct Conv2d {
    weight: Tensor,
    bias: Option<Tensor>,
    padding: usize,
    stride: usize,
}

impl Conv2d {
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        vb: VarBuilder,
        c_in: usize,
        c_out: usize,
        kernel: usize,
        padding: usize,
        stride: usize,
        bias: bool,
    ) -> candle::Result<Self> {
        let bound = 1.0 / ((c_in * kernel * kernel) as f64).sqrt();
        let init = Init::Uniform { lo: -bound, up: bound };
        let weight = vb.get_with_hints((c_out, c_in, kernel, kernel), "weight", init)?;
        let bias = if bias { Some(vb.get_with_hints(c_out, "bias", init)?) } else { None };
        Ok(Self { weight, bias, padding, stride })
    }
}

impl Module for Conv2d {
    fn forward(&self, x: &Tensor) -> candle::Result<Tensor> {
        crate::conv::conv2d_with_bias(x, &self.weight, self.bias.as_ref(), self.padding, self.stride)
    }
}

/// GroupNorm with affine terms (`weight` = 1, `bias` = 0 at init).
#[derive(Debug, Clone)]
pub struct GroupNorm {
    weight: Tensor,
    bias: Tensor,
    num_groups: usize,
    eps: f64,
}

impl GroupNorm {
    pub fn new(vb: VarBuilder, num_groups: usize, channels: usize, eps: f64) -> candle::Result<Self> {
        if num_groups == 0 || channels % num_groups != 0 {
            candle::bail!("GroupNorm: {num_groups} groups do not divide {channels} channels");
        }
        let weight = vb.get_with_hints(channels, "weight", Init::Const(1.0))?;
        let bias = vb.get_with_hints(channels, "bias", Init::Const(0.0))?;
        Ok(Self { weight, bias, num_groups, eps })
    }
}

impl Module for GroupNorm {
    fn forward(&self, x: &Tensor) -> candle::Result<Tensor> {
        crate::group_norm(x, self.num_groups, &self.weight, &self.bias, self.eps)
    }
}

/// LayerNorm over the last axis with affine terms.
#[derive(Debug, Clone)]
pub struct LayerNorm {
    weight: Tensor,
    bias: Tensor,
    eps: f64,
}

impl LayerNorm {
    pub fn new(vb: VarBuilder, dim: usize, eps: f64) -> candle::Result<Self> {
        let weight = vb.get_with_hints(dim, "weight", Init::Const(1.0))?;
        let bias = vb.get_with_hints(dim, "bias", Init::Const(0.0))?;
        Ok(Self { weight, bias, eps })
    }
}

impl Module for LayerNorm {
    fn forward(&self, x: &Tensor) -> candle::Result<Tensor> {
        crate::layer_norm(x, &self.weight, &self.bias, self.eps)
    }
}
