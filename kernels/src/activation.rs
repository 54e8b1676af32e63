//! Activations: Mish, GELU (erf), quick GELU (CLIP's `x * sigmoid(1.702 x)`), SiLU.
//!
//! candle's composed activations are several element-wise passes each (and `ops::mish`'s backward is `NaN`
//! once `exp` overflows); the fused ones are a single pass forward and a single pass backward.

use candle_core::{self as candle, CpuStorage, CustomOp1, CustomOp2, Layout, Shape, Tensor};

use crate::cpu::{contiguous_f32, par_map};
use crate::use_fused;

#[inline]
fn softplus(x: f32) -> f32 {
    if x > 20.0 {
        x
    } else {
        x.exp().ln_1p()
    }
}

#[inline]
fn mish_f(x: f32) -> f32 {
    x * softplus(x).tanh()
}

#[inline]
fn mish_grad_f(x: f32) -> f32 {
    let t = softplus(x).tanh();
    let sig = 1.0 / (1.0 + (-x).exp());
    t + x * (1.0 - t * t) * sig
}

struct Mish;

impl CustomOp1 for Mish {
    fn name(&self) -> &'static str {
        "falcon-mish"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> candle::Result<(CpuStorage, Shape)> {
        let x = contiguous_f32(s, l, "mish")?;
        let mut out = vec![0f32; x.len()];
        par_map(&mut out, |o, off| {
            for (i, v) in o.iter_mut().enumerate() {
                *v = mish_f(x[off + i]);
            }
        });
        Ok((CpuStorage::F32(out), l.shape().clone()))
    }

    fn bwd(&self, arg: &Tensor, _res: &Tensor, grad_res: &Tensor) -> candle::Result<Option<Tensor>> {
        let g = arg.contiguous()?.apply_op2_no_bwd(&grad_res.contiguous()?, &MishGrad)?;
        Ok(Some(g))
    }
}

struct MishGrad;

impl CustomOp2 for MishGrad {
    fn name(&self) -> &'static str {
        "falcon-mish-grad"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> candle::Result<(CpuStorage, Shape)> {
        let x = contiguous_f32(s1, l1, "mish-grad")?;
        let g = contiguous_f32(s2, l2, "mish-grad")?;
        if x.len() != g.len() {
            candle::bail!("mish-grad: {} values against {} gradients", x.len(), g.len());
        }
        let mut out = vec![0f32; x.len()];
        par_map(&mut out, |o, off| {
            for (i, v) in o.iter_mut().enumerate() {
                *v = g[off + i] * mish_grad_f(x[off + i]);
            }
        });
        Ok((CpuStorage::F32(out), l1.shape().clone()))
    }
}

/// Mish, `x * tanh(softplus(x))`: fused kernel for contiguous f32 on CPU, candle's composed op otherwise.
pub fn mish(xs: &Tensor) -> candle::Result<Tensor> {
    if use_fused(xs) {
        xs.contiguous()?.apply_op1(Mish)
    } else {
        mish_reference(xs)
    }
}

/// The composed candle Mish.
pub fn mish_reference(xs: &Tensor) -> candle::Result<Tensor> {
    candle_nn::ops::mish(xs)
}

/// GELU with the exact erf form (what `torch.nn.GELU()` computes).
pub fn gelu(xs: &Tensor) -> candle::Result<Tensor> {
    gelu_reference(xs)
}

/// The composed candle GELU (erf).
pub fn gelu_reference(xs: &Tensor) -> candle::Result<Tensor> {
    xs.gelu_erf()
}

/// CLIP's activation, `x * sigmoid(1.702 x)`.
pub fn quick_gelu(xs: &Tensor) -> candle::Result<Tensor> {
    quick_gelu_reference(xs)
}

/// The composed candle quick GELU.
pub fn quick_gelu_reference(xs: &Tensor) -> candle::Result<Tensor> {
    xs * candle_nn::ops::sigmoid(&(xs * 1.702f64)?)?
}

/// SiLU, `x * sigmoid(x)`.
pub fn silu(xs: &Tensor) -> candle::Result<Tensor> {
    silu_reference(xs)
}

/// The composed candle SiLU.
pub fn silu_reference(xs: &Tensor) -> candle::Result<Tensor> {
    xs * candle_nn::ops::sigmoid(xs)?
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    #[test]
    fn fused_mish_matches_candle_forward_and_backward() -> candle::Result<()> {
        let dev = Device::Cpu;
        let xs: Vec<f32> = (-60..60).map(|i| i as f32 * 0.25).chain([100.0, -100.0]).collect();
        let n = xs.len();
        let x = candle::Var::from_vec(xs.clone(), n, &dev)?;
        let ours = mish(x.as_tensor())?;
        let x_small = Tensor::from_vec(xs[..n - 2].to_vec(), n - 2, &dev)?;
        let theirs = candle_nn::ops::mish(&x_small)?;
        let diff = (ours.narrow(0, 0, n - 2)? - &theirs)?.abs()?.max(0)?.to_scalar::<f32>()?;
        assert!(diff < 1e-5, "forward differs by {diff}");
        let grads = ours.sum_all()?.backward()?;
        let g = grads.get(&x).unwrap().to_vec1::<f32>()?;
        for (i, &xv) in xs.iter().enumerate() {
            let h = 1e-2f32;
            let fd = (mish_f(xv + h) - mish_f(xv - h)) / (2.0 * h);
            assert!((g[i] - fd).abs() < 1e-2, "grad at {xv}: {} vs {fd}", g[i]);
            assert!(g[i].is_finite());
        }
        Ok(())
    }
}
