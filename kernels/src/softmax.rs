//! Softmax over the last axis.
//!
//! Fused forward: one row at a time, max, `exp(x - max)` and the normalisation in two passes over a row that
//! stays in cache. Backward uses the saved output: `dx = y * (g - sum(g * y))` per row, one op.

use candle_core::{self as candle, CpuStorage, CustomOp1, CustomOp2, Layout, Shape, Tensor, D};

use crate::activation::{fast_exp, with_simd};
use crate::cpu::contiguous_f32;
use crate::norm::{dot, par_rows};
use crate::profile::record;
use crate::use_fused;

/// Rows of `d` values (the last axis).
struct Softmax {
    d: usize,
}

impl CustomOp1 for Softmax {
    fn name(&self) -> &'static str {
        "falcon-softmax"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> candle::Result<(CpuStorage, Shape)> {
        let x = contiguous_f32(s, l, "softmax")?;
        let d = self.d;
        let mut out = vec![0f32; x.len()];
        // A named inline(always) body so that it is compiled into `with_simd`'s AVX2 function (exp-bound).
        par_rows(&mut out, d, |part, off| with_simd(|| softmax_rows(part, &x[off..], d)));
        Ok((CpuStorage::F32(out), l.shape().clone()))
    }

    fn bwd(&self, _arg: &Tensor, res: &Tensor, grad_res: &Tensor) -> candle::Result<Option<Tensor>> {
        Ok(Some(res.apply_op2_no_bwd(&grad_res.contiguous()?, &SoftmaxGrad { d: self.d })?))
    }
}

/// Softmax of each `d`-value row of `x` into `out`.
#[inline(always)]
pub(crate) fn softmax_rows(out: &mut [f32], x: &[f32], d: usize) {
    for (yr, xr) in out.chunks_exact_mut(d).zip(x.chunks_exact(d)) {
        let max = row_max(xr);
        for (y, &v) in yr.iter_mut().zip(xr) {
            *y = fast_exp(v - max);
        }
        // The max itself gives exp(0) = 1, so the sum is at least 1.
        let inv = 1.0 / crate::norm::sum(yr);
        for y in yr.iter_mut() {
            *y *= inv;
        }
    }
}

/// Row maximum with 16 lanes (vectorises, unlike a fold over `f32::max`).
#[inline(always)]
fn row_max(x: &[f32]) -> f32 {
    let mut acc = [f32::NEG_INFINITY; 16];
    let chunks = x.chunks_exact(16);
    let mut m = chunks.remainder().iter().fold(f32::NEG_INFINITY, |m, &v| if v > m { v } else { m });
    for c in chunks {
        for i in 0..16 {
            acc[i] = if c[i] > acc[i] { c[i] } else { acc[i] };
        }
    }
    for a in acc {
        m = if a > m { a } else { m };
    }
    m
}

/// `(y, g) -> y * (g - sum(g * y))` per row.
struct SoftmaxGrad {
    d: usize,
}

impl CustomOp2 for SoftmaxGrad {
    fn name(&self) -> &'static str {
        "falcon-softmax-grad"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> candle::Result<(CpuStorage, Shape)> {
        let y = contiguous_f32(s1, l1, "softmax-grad")?;
        let g = contiguous_f32(s2, l2, "softmax-grad")?;
        if y.len() != g.len() {
            candle::bail!("softmax-grad: {} values against {} gradients", y.len(), g.len());
        }
        let d = self.d;
        let mut out = vec![0f32; y.len()];
        par_rows(&mut out, d, |part, off| {
            for ((dr, yr), gr) in part.chunks_exact_mut(d).zip(y[off..].chunks_exact(d)).zip(g[off..].chunks_exact(d)) {
                let s = dot(gr, yr);
                for ((dv, &yv), &gv) in dr.iter_mut().zip(yr).zip(gr) {
                    *dv = yv * (gv - s);
                }
            }
        });
        Ok((CpuStorage::F32(out), l1.shape().clone()))
    }
}

/// Softmax over the last axis.
pub fn softmax_last_dim(x: &Tensor) -> candle::Result<Tensor> {
    record("softmax", &[x.dims()], &[]);
    if use_fused(x) && x.rank() > 0 {
        let d = x.dim(D::Minus1)?;
        x.contiguous()?.apply_op1(Softmax { d })
    } else {
        softmax_reference(x)
    }
}

/// The composed reference: `exp(x - max) / sum`.
pub fn softmax_reference(x: &Tensor) -> candle::Result<Tensor> {
    let max = x.max_keepdim(D::Minus1)?;
    let e = x.broadcast_sub(&max)?.exp()?;
    e.broadcast_div(&e.sum_keepdim(D::Minus1)?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::activation::tests::check;
    use crate::randn;
    use candle_core::{Device, Var};
    use rand::{rngs::StdRng, SeedableRng};

    #[test]
    fn fused_softmax_matches_reference() -> candle::Result<()> {
        let mut rng = StdRng::seed_from_u64(4);
        let dev = Device::Cpu;
        for shape in [vec![4, 1], vec![5, 3], vec![2, 3, 77], vec![3, 769], vec![36, 50, 50], vec![1400, 769]] {
            let x = (randn(&mut rng, shape.as_slice(), &dev)? * 4.0)?;
            check(
                &format!("softmax {shape:?}"),
                &|t| softmax_last_dim(&t[0]),
                &|t| softmax_reference(&t[0]),
                &[x],
                1e-4,
                1e-6,
            )?;
        }
        let x = randn(&mut rng, (13, 6), &dev)?;
        check(
            "softmax transposed",
            &|t| softmax_last_dim(&t[0].t()?),
            &|t| softmax_reference(&t[0].t()?),
            &[x],
            1e-4,
            1e-6,
        )
    }

    #[test]
    fn fused_softmax_is_finite_on_extreme_inputs() -> candle::Result<()> {
        let xs = [1e30f32, -1e30, 1e4, -1e4, 0.0, 88.0, -88.0, 3e38];
        let x = Var::from_slice(&xs, (2, 4), &Device::Cpu)?;
        let y = softmax_last_dim(x.as_tensor())?;
        let w = Tensor::new(&[[1f32, 2., 3., 4.], [5., 6., 7., 8.]], &Device::Cpu)?;
        let g = (&y * &w)?.sum_all()?.backward()?.get(&x).unwrap().flatten_all()?.to_vec1::<f32>()?;
        let y = y.flatten_all()?.to_vec1::<f32>()?;
        let yr = softmax_reference(&Tensor::from_slice(&xs, (2, 4), &Device::Cpu)?)?.flatten_all()?.to_vec1::<f32>()?;
        for i in 0..8 {
            assert!(y[i].is_finite() && g[i].is_finite(), "softmax at {}: {} grad {}", xs[i], y[i], g[i]);
            assert!((y[i] - yr[i]).abs() < 1e-6, "softmax at {}: {} vs {}", xs[i], y[i], yr[i]);
        }
        Ok(())
    }
}
