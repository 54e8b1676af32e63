//! Fused CPU kernels and small helpers shared by the model files.
//!
//! candle's `ops::mish` is four element-wise ops (and its backward is `NaN` once `exp` overflows); this
//! one is a single pass forward and a single pass backward, split over threads for large tensors.

use candle_core::{self as candle, CpuStorage, CustomOp1, CustomOp2, DType, Device, Layout, Shape, Tensor};
use rand::Rng;

const PAR_MIN: usize = 1 << 15;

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

fn par_map(out: &mut [f32], f: impl Fn(&mut [f32], usize) + Sync) {
    let threads = std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1);
    if out.len() < PAR_MIN || threads < 2 {
        f(out, 0);
        return;
    }
    let chunk = out.len().div_ceil(threads);
    std::thread::scope(|s| {
        for (i, part) in out.chunks_mut(chunk).enumerate() {
            let f = &f;
            s.spawn(move || f(part, i * chunk));
        }
    });
}

fn contiguous_f32<'a>(s: &'a CpuStorage, l: &Layout, op: &str) -> candle::Result<&'a [f32]> {
    let data = match s {
        CpuStorage::F32(d) => d,
        _ => candle::bail!("{op}: only f32 is supported"),
    };
    match l.contiguous_offsets() {
        Some((a, b)) => Ok(&data[a..b]),
        None => candle::bail!("{op}: input must be contiguous"),
    }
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
    if xs.device().is_cpu() && xs.dtype() == DType::F32 {
        xs.contiguous()?.apply_op1(Mish)
    } else {
        candle_nn::ops::mish(xs)
    }
}

/// Standard-normal tensor drawn from `rng` (candle's CPU generator cannot be seeded).
pub fn randn<R: Rng + ?Sized, S: Into<Shape>>(rng: &mut R, shape: S, device: &Device) -> candle::Result<Tensor> {
    let shape = shape.into();
    let n = shape.elem_count();
    let mut v = Vec::with_capacity(n + 1);
    while v.len() < n {
        // Box-Muller: two normals from two uniforms in (0, 1].
        let u1: f32 = 1.0 - rng.random::<f32>();
        let u2: f32 = rng.random::<f32>();
        let r = (-2.0 * u1.ln()).sqrt();
        let a = std::f32::consts::TAU * u2;
        v.push(r * a.cos());
        v.push(r * a.sin());
    }
    v.truncate(n);
    Tensor::from_vec(v, shape, device)
}

#[cfg(test)]
mod tests {
    use super::*;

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
