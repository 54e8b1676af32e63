//! Inference linear layer `y = x W^T + bias (+ residual)` as one gemm that accumulates into a destination
//! pre-filled with the bias (and the residual).
//!
//! candle's matmul zero-fills its output and the bias and the transformer's residual are then two more
//! element-wise passes, each with its own allocation (`Tensor::add` was about 10% of a CLIP forward). The gemm
//! crate computes `dst = dst + x W^T` directly, so the epilogue costs one write of `dst` instead of three
//! passes. Forward only: with gradients tracked the composed ops run (candle's backward).

use candle_core::{self as candle, Tensor};
use gemm::{gemm, Parallelism};

use crate::cpu::{threads, with_f32};
use crate::profile::record;
use crate::use_fused;

/// `x [M, K] @ w_t [K, N] + bias [N] + residual [M, N]`, with `w_t` the transposed (`[in, out]`) weight.
pub fn linear(x: &Tensor, w_t: &Tensor, bias: Option<&Tensor>, residual: Option<&Tensor>) -> candle::Result<Tensor> {
    record("linear", &[x.dims(), w_t.dims()], &[bias.is_some() as usize, residual.is_some() as usize]);
    let tracked =
        x.track_op() || w_t.track_op() || bias.is_some_and(|b| b.track_op()) || residual.is_some_and(|r| r.track_op());
    let all_fused = use_fused(x) && use_fused(w_t) && bias.is_none_or(use_fused) && residual.is_none_or(use_fused);
    if all_fused && !tracked {
        linear_fused(x, w_t, bias, residual)
    } else {
        linear_reference(x, w_t, bias, residual)
    }
}

/// The composed reference: candle's matmul and broadcast adds.
pub fn linear_reference(
    x: &Tensor,
    w_t: &Tensor,
    bias: Option<&Tensor>,
    residual: Option<&Tensor>,
) -> candle::Result<Tensor> {
    let mut y = x.matmul(w_t)?;
    if let Some(b) = bias {
        y = y.broadcast_add(b)?;
    }
    if let Some(r) = residual {
        y = (y + r)?;
    }
    Ok(y)
}

fn linear_fused(x: &Tensor, w_t: &Tensor, bias: Option<&Tensor>, residual: Option<&Tensor>) -> candle::Result<Tensor> {
    let (m, k) = x.dims2()?;
    let (k2, n) = w_t.dims2()?;
    if k != k2 {
        candle::bail!("linear: x is [{m}, {k}] but the weight is [{k2}, {n}]");
    }
    if let Some(b) = bias {
        if b.dims() != [n] {
            candle::bail!("linear: bias is {:?}, expected [{n}]", b.dims());
        }
    }
    if let Some(r) = residual {
        if r.dims() != [m, n] {
            candle::bail!("linear: residual is {:?}, expected [{m}, {n}]", r.dims());
        }
    }
    let mut dst = match residual {
        Some(r) => with_f32(&r.contiguous()?, "linear", |r| r.to_vec())?,
        None => vec![0f32; m * n],
    };
    if let Some(b) = bias {
        with_f32(&b.contiguous()?, "linear", |b| {
            for row in dst.chunks_exact_mut(n) {
                row.iter_mut().zip(b).for_each(|(d, v)| *d += v);
            }
        })?;
    }
    let (x, w_t) = (x.contiguous()?, w_t.contiguous()?);
    let parallelism = if threads() > 1 { Parallelism::Rayon(threads()) } else { Parallelism::None };
    with_f32(&x, "linear", |xs| {
        with_f32(&w_t, "linear", |ws| {
            // SAFETY: dst is m x n, xs m x k and ws k x n, all row-major, checked above and alive for the call.
            unsafe {
                gemm(
                    m,
                    n,
                    k,
                    dst.as_mut_ptr(),
                    1,
                    n as isize,
                    true,
                    xs.as_ptr(),
                    1,
                    k as isize,
                    ws.as_ptr(),
                    1,
                    n as isize,
                    1.0,
                    1.0,
                    false,
                    false,
                    false,
                    parallelism,
                )
            }
        })
    })??;
    Tensor::from_vec(dst, (m, n), x.device())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::activation::tests::close;
    use candle_core::{Device, Var};
    use rand::{rngs::StdRng, SeedableRng};

    #[test]
    fn fused_linear_matches_candle_with_and_without_bias_and_residual() -> candle::Result<()> {
        let mut rng = StdRng::seed_from_u64(3);
        for (m, k, n) in [(1, 1, 1), (7, 13, 5), (150, 768, 2304), (33, 70, 129)] {
            let x = crate::randn(&mut rng, (m, k), &Device::Cpu)?;
            let w_t = crate::randn(&mut rng, (k, n), &Device::Cpu)?;
            let b = crate::randn(&mut rng, n, &Device::Cpu)?;
            let r = crate::randn(&mut rng, (m, n), &Device::Cpu)?;
            for (bias, residual) in [(None, None), (Some(&b), None), (None, Some(&r)), (Some(&b), Some(&r))] {
                let ours = linear_fused(&x, &w_t, bias, residual)?;
                let theirs = linear_reference(&x, &w_t, bias, residual)?;
                let e = close(&ours, &theirs, 1e-4, 1e-4)?;
                assert!(
                    e <= 1.0,
                    "[{m},{k}]x[{k},{n}] bias {} residual {}: off by {e}x",
                    bias.is_some(),
                    residual.is_some()
                );
            }
        }
        // A transposed (non-contiguous) input is accepted.
        let x = crate::randn(&mut rng, (9, 4), &Device::Cpu)?.t()?;
        let w_t = crate::randn(&mut rng, (9, 3), &Device::Cpu)?;
        assert!(close(&linear_fused(&x, &w_t, None, None)?, &x.matmul(&w_t)?, 1e-5, 1e-5)? <= 1.0);
        Ok(())
    }

    #[test]
    fn shapes_are_checked_and_gradients_still_flow() -> candle::Result<()> {
        let dev = Device::Cpu;
        let x = Tensor::ones((2, 3), candle::DType::F32, &dev)?;
        let w = Tensor::ones((3, 4), candle::DType::F32, &dev)?;
        let bad_bias = Tensor::ones(5, candle::DType::F32, &dev)?;
        assert!(linear(&x, &w, Some(&bad_bias), None).unwrap_err().to_string().contains("bias"));
        assert!(linear(&x, &x, None, None).is_err());
        // A variable takes the composed path, so training through `linear` still has gradients.
        let wv = Var::from_tensor(&w)?;
        let grads = linear(&x, wv.as_tensor(), None, None)?.sum_all()?.backward()?;
        assert_eq!(grads.get(wv.as_tensor()).expect("gradient").to_vec2::<f32>()?, vec![vec![2f32; 4]; 3]);
        Ok(())
    }
}
