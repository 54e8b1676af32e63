//! Layers over the kernels, loading the same variable names as `candle_nn` (`weight`, `bias`) so checkpoints
//! and Hugging Face weights load unchanged.

use std::sync::{Arc, OnceLock};

use candle_core::{self as candle, Module, Tensor};
use candle_nn::{Init, VarBuilder};

use crate::packed::PackedWeight;

/// `y = x W^T + b` over the last axis, `W` `[out, in]` as PyTorch stores it.
///
/// A frozen f32 CPU weight (loaded from a checkpoint, not a training variable) is packed once for the
/// AVX-512 microkernel ([`crate::linear_packed`]) and only packed: the plain `W^T` is rebuilt from the
/// panels the first time a composed path asks for it (gradients through the input, [`crate::Mode::Composed`]), so
/// a frozen CLIP is not held twice. Other weights keep `W^T` contiguous: candle's matmul against a
/// transposed view is up to 2x slower (`cargo bench -p falcon-kernels --bench design -- layout`).
#[derive(Debug, Clone)]
pub struct Linear {
    weight_t: OnceLock<Tensor>,
    packed: Option<Arc<PackedWeight>>,
    bias: Option<Tensor>,
    device: candle::Device,
}

impl Linear {
    /// Loads `weight` (and `bias`); PyTorch's default initialisation when the builder creates variables.
    pub fn new(vb: VarBuilder, d_in: usize, d_out: usize, bias: bool) -> candle::Result<Self> {
        let (weight, bias) = Self::load_parts(vb, d_in, d_out, bias)?;
        Self::from_parts(weight, bias)
    }

    /// `weight [out, in]` and `bias [out]` as [`Linear::new`] loads them, for layers that combine several
    /// (a fused q/k/v projection).
    pub fn load_parts(
        vb: VarBuilder,
        d_in: usize,
        d_out: usize,
        bias: bool,
    ) -> candle::Result<(Tensor, Option<Tensor>)> {
        let bound = 1.0 / (d_in as f64).sqrt();
        let init = Init::Uniform { lo: -bound, up: bound };
        let weight = vb.get_with_hints((d_out, d_in), "weight", init)?;
        let bias = if bias { Some(vb.get_with_hints(d_out, "bias", init)?) } else { None };
        Ok((weight, bias))
    }

    /// From a `[out, in]` weight (PyTorch's layout).
    pub fn from_parts(weight: Tensor, bias: Option<Tensor>) -> candle::Result<Self> {
        let packed = if weight.track_op() { None } else { PackedWeight::pack_out_in(&weight)?.map(Arc::new) };
        let plain = OnceLock::new();
        if packed.is_none() {
            let _ = plain.set(weight.t()?.contiguous()?);
        }
        Ok(Self { weight_t: plain, packed, bias, device: weight.device().clone() })
    }

    /// `W^T [in, out]`, rebuilt from the panels (once) for a packed weight.
    fn weight_t(&self) -> candle::Result<&Tensor> {
        if let Some(w) = self.weight_t.get() {
            return Ok(w);
        }
        let packed = self.packed.as_ref().expect("a Linear holds a plain or a packed weight");
        let _ = self.weight_t.set(packed.unpack(&self.device)?);
        Ok(self.weight_t.get().expect("just set"))
    }

    /// The weight in PyTorch's `[out, in]` layout (a view).
    pub fn weight(&self) -> candle::Result<Tensor> {
        self.weight_t()?.t()
    }

    pub fn bias(&self) -> Option<&Tensor> {
        self.bias.as_ref()
    }

    pub fn forward(&self, x: &Tensor) -> candle::Result<Tensor> {
        self.apply(x, None, false)
    }

    /// `x W^T + b + residual` (a transformer's skip connection folded into the matmul's output).
    pub fn forward_with_residual(&self, x: &Tensor, residual: Option<&Tensor>) -> candle::Result<Tensor> {
        self.apply(x, residual, false)
    }

    /// `quick_gelu(x W^T + b)` (CLIP's MLP input layer), the activation fused into the product's output.
    pub fn forward_quick_gelu(&self, x: &Tensor) -> candle::Result<Tensor> {
        self.apply(x, None, true)
    }

    fn apply(&self, x: &Tensor, residual: Option<&Tensor>, quick_gelu: bool) -> candle::Result<Tensor> {
        let dims = x.dims().to_vec();
        let d_in = *dims.last().unwrap_or(&0);
        let x2 = if dims.len() == 2 { x.clone() } else { x.reshape(((), d_in))? };
        let d_out = match &self.packed {
            Some(p) => p.dims().1,
            None => self.weight_t()?.dim(1)?,
        };
        let residual = residual.map(|r| r.reshape((x2.dim(0)?, d_out))).transpose()?;
        let bias = self.bias.as_ref();
        let frozen = [Some(&x2), bias, residual.as_ref()].into_iter().flatten().all(|t| !t.track_op());
        let y = match &self.packed {
            Some(p) if frozen && crate::use_fused(&x2) => {
                crate::linear_packed(&x2, p, bias, residual.as_ref(), quick_gelu)?
            }
            _ if quick_gelu => crate::linear_quick_gelu(&x2, self.weight_t()?, bias)?,
            _ => crate::linear(&x2, self.weight_t()?, bias, residual.as_ref())?,
        };
        if dims.len() == 2 {
            Ok(y)
        } else {
            let mut out = dims;
            *out.last_mut().expect("at least one axis") = d_out;
            y.reshape(out)
        }
    }
}

impl Module for Linear {
    fn forward(&self, x: &Tensor) -> candle::Result<Tensor> {
        Linear::forward(self, x)
    }
}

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
        if num_groups == 0 || !channels.is_multiple_of(num_groups) {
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::activation::tests::close;
    use crate::{with_mode, Mode};
    use candle_core::{Device, Var};
    use rand::{rngs::StdRng, SeedableRng};

    #[test]
    fn frozen_linear_is_packed_and_agrees_with_the_composed_path() -> candle::Result<()> {
        let mut rng = StdRng::seed_from_u64(9);
        let dev = Device::Cpu;
        let (w, b) = (crate::randn(&mut rng, (70, 33), &dev)?, crate::randn(&mut rng, 70, &dev)?);
        let layer = Linear::from_parts(w.clone(), Some(b.clone()))?;
        assert_eq!(layer.packed.is_some(), crate::packed::available());
        let x = crate::randn(&mut rng, (2, 5, 33), &dev)?;
        let r = crate::randn(&mut rng, (2, 5, 70), &dev)?;
        // The same packed layer in either mode (composed: candle's matmul on the weight rebuilt from the panels).
        for mode in Mode::BOTH {
            let expected = (x.broadcast_matmul(&w.t()?)?.broadcast_add(&b)? + &r)?;
            let y = with_mode(mode, || layer.forward_with_residual(&x, Some(&r)))?;
            assert!(close(&y, &expected, 1e-4, 1e-4)? <= 1.0, "{} mode", mode.name());
            let expected = crate::activation::quick_gelu_reference(&x.broadcast_matmul(&w.t()?)?.broadcast_add(&b)?)?;
            let y = with_mode(mode, || layer.forward_quick_gelu(&x))?;
            assert!(close(&y, &expected, 1e-4, 1e-4)? <= 1.0, "{} mode, quick GELU", mode.name());
        }
        // The weight comes back from the panels unchanged, and an input that tracks gradients gets them.
        assert_eq!(layer.weight()?.to_vec2::<f32>()?, w.to_vec2::<f32>()?);
        let xv = Var::from_tensor(&x)?;
        let grads = layer.forward(xv.as_tensor())?.sum_all()?.backward()?;
        let gx = grads.get(xv.as_tensor()).expect("gradient of the input");
        let expected = w.sum(0)?.broadcast_as((2, 5, 33))?;
        assert!(close(gx, &expected, 1e-4, 1e-4)? <= 1.0);
        Ok(())
    }

    #[test]
    fn trainable_linear_keeps_its_plain_weight_and_trains() -> candle::Result<()> {
        let dev = Device::Cpu;
        let w = Var::from_tensor(&Tensor::ones((3, 2), candle::DType::F32, &dev)?)?;
        let layer = Linear::from_parts(w.as_tensor().clone(), None)?;
        assert!(layer.packed.is_none(), "a variable is not packed");
        let x = Tensor::ones((4, 2), candle::DType::F32, &dev)?;
        let grads = layer.forward(&x)?.sum_all()?.backward()?;
        assert_eq!(grads.get(w.as_tensor()).expect("weight gradient").to_vec2::<f32>()?, vec![vec![4f32; 2]; 3]);
        Ok(())
    }
}
