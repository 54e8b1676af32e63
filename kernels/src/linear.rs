//! Inference linear layer `y = x W^T + bias (+ residual)` as one gemm that accumulates into a destination
//! pre-filled with the bias (and the residual).
//!
//! candle's matmul zero-fills its output and the bias and the transformer's residual are then two more
//! element-wise passes, each with its own allocation (`Tensor::add` was about 10% of a CLIP forward). The gemm
//! crate computes `dst = dst + x W^T` directly, so the epilogue costs one write of `dst` instead of three
//! passes. Forward only: with gradients tracked the composed ops run (candle's backward). A frozen weight can
//! instead be packed once ([`crate::packed`]) for an AVX-512 microkernel; both share the prefill, the column
//! split over threads and the epilogue here.

use candle_core::{self as candle, Tensor};

use crate::cpu::{gemm_into, par_ranges, threads, with_f32, Operand, SendPtr};
use crate::packed::{PackedWeight, PANEL};
use crate::profile::record;
use crate::use_fused;

/// Below this many output columns per thread the split is not worth a thread.
const COLUMNS_PER_THREAD: usize = 128;

/// `x [M, K] @ w_t [K, N] + bias [N] + residual [M, N]`, with `w_t` the transposed (`[in, out]`) weight.
pub fn linear(x: &Tensor, w_t: &Tensor, bias: Option<&Tensor>, residual: Option<&Tensor>) -> candle::Result<Tensor> {
    record("linear", &[x.dims(), w_t.dims()], &[bias.is_some() as usize, residual.is_some() as usize]);
    if takes_fused(&[Some(x), Some(w_t), bias, residual]) {
        linear_fused(x, w_t, bias, residual)
    } else {
        linear_reference(x, w_t, bias, residual)
    }
}

/// `quick_gelu(x W^T + bias)`, CLIP's MLP input layer: the activation runs on each thread's output columns
/// right after its gemm, while they are in cache, instead of as another pass over the whole output.
pub fn linear_quick_gelu(x: &Tensor, w_t: &Tensor, bias: Option<&Tensor>) -> candle::Result<Tensor> {
    record("linear", &[x.dims(), w_t.dims()], &[bias.is_some() as usize, 0]);
    if takes_fused(&[Some(x), Some(w_t), bias]) {
        record("quick_gelu", &[&[x.dim(0)?, w_t.dim(1)?]], &[]);
        linear_fused_with(x, Weights::Plain(w_t), bias, None, Some(crate::activation::quick_gelu_in_place))
    } else {
        crate::activation::quick_gelu(&linear_reference(x, w_t, bias, None)?)
    }
}

/// `x [M, K] @ W + bias [N] + residual [M, N]` over a weight packed at load ([`PackedWeight`]), and quick GELU
/// on the output with `quick_gelu` (CLIP's fc1). Forward only: the caller takes the composed path when `x`
/// tracks gradients ([`crate::nn::Linear`] does).
pub fn linear_packed(
    x: &Tensor,
    w: &PackedWeight,
    bias: Option<&Tensor>,
    residual: Option<&Tensor>,
    quick_gelu: bool,
) -> candle::Result<Tensor> {
    let (k, n) = w.dims();
    record("linear_packed", &[x.dims(), &[k, n]], &[bias.is_some() as usize, residual.is_some() as usize]);
    let epilogue = quick_gelu.then_some(crate::activation::quick_gelu_in_place as Epilogue);
    if quick_gelu {
        record("quick_gelu", &[&[x.dim(0)?, n]], &[]);
    }
    linear_fused_with(x, Weights::Packed(w), bias, residual, epilogue)
}

/// Whether the fused path applies: every operand an f32 CPU tensor with fused kernels on, none tracking
/// gradients (the fused linear has no backward).
fn takes_fused(operands: &[Option<&Tensor>]) -> bool {
    operands.iter().flatten().all(|t| use_fused(t) && !t.track_op())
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
    linear_fused_with(x, Weights::Plain(w_t), bias, residual, None)
}

/// The weight operand: a `[K, N]` tensor for the gemm crate, or packed panels for the AVX-512 microkernel.
#[derive(Clone, Copy)]
enum Weights<'a> {
    Plain(&'a Tensor),
    Packed(&'a PackedWeight),
}

/// An element-wise function applied to the output in place.
type Epilogue = fn(&mut [f32]);

fn linear_fused_with(
    x: &Tensor,
    w: Weights,
    bias: Option<&Tensor>,
    residual: Option<&Tensor>,
    epilogue: Option<Epilogue>,
) -> candle::Result<Tensor> {
    let (m, k) = x.dims2()?;
    let (k2, n) = match w {
        Weights::Plain(w_t) => w_t.dims2()?,
        Weights::Packed(p) => p.dims(),
    };
    if k != k2 {
        candle::bail!("linear: x is [{m}, {k}] but the weight is [{k2}, {n}]");
    }
    let mut dst = prefilled(m, n, bias, residual)?;
    let x = x.contiguous()?;
    let parts = threads().min(n.div_ceil(COLUMNS_PER_THREAD)).max(1);
    let dst_ptr = SendPtr(dst.as_mut_ptr());
    // Output columns split over threads (each its own columns of dst), an epilogue on each thread's columns
    // while they are in cache.
    let finish = |c0: usize, c1: usize| {
        if let Some(f) = epilogue {
            for r in 0..m {
                // SAFETY: row r, columns c0..c1 of dst (m x n), this thread's own.
                f(unsafe { std::slice::from_raw_parts_mut(dst_ptr.get().add(r * n + c0), c1 - c0) });
            }
        }
    };
    with_f32(&x, "linear", |xs| match w {
        Weights::Plain(w_t) => {
            let w_t = w_t.contiguous()?;
            with_f32(&w_t, "linear", |ws| {
                let (lhs, rhs) = (Operand::row_major(xs, k), Operand::row_major(ws, n));
                // Each thread a single-threaded gemm over its slice of the weight: 3-7% faster than the gemm
                // crate's own threading on ViT-B/32's linears (`cargo bench -p falcon-kernels --bench design --
                // split`).
                let per = n.div_ceil(parts).div_ceil(16) * 16;
                par_ranges(n, per, |c0, c1| {
                    let rhs = Operand { data: &rhs.data[c0..], ..rhs };
                    // SAFETY: columns c0..c1 of dst (m x n, row-major) and of the weight; threads own
                    // disjoint column ranges.
                    unsafe { gemm_into(dst_ptr.get().add(c0), n, m, c1 - c0, k, lhs, rhs, true, parts == 1) };
                    finish(c0, c1);
                });
            })
        }
        Weights::Packed(p) => {
            let panels = p.panels();
            par_ranges(panels, panels.div_ceil(parts), |p0, p1| {
                // SAFETY: dst is m x n, prefilled; threads own disjoint panel (column) ranges.
                unsafe { p.multiply_panels(dst_ptr.get(), xs, m, p0, p1) };
                finish(p0 * PANEL, (p1 * PANEL).min(n));
            });
            Ok(())
        }
    })??;
    Tensor::from_vec(dst, (m, n), x.device())
}

/// The output before the product is accumulated into it: `residual` (or zeros) plus `bias` on every row.
fn prefilled(m: usize, n: usize, bias: Option<&Tensor>, residual: Option<&Tensor>) -> candle::Result<Vec<f32>> {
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
    Ok(dst)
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
    fn fused_quick_gelu_epilogue_matches_linear_then_activation() -> candle::Result<()> {
        let mut rng = StdRng::seed_from_u64(4);
        for (m, k, n) in [(3, 5, 7), (150, 64, 300), (20, 33, 1000)] {
            let x = crate::randn(&mut rng, (m, k), &Device::Cpu)?;
            let w_t = crate::randn(&mut rng, (k, n), &Device::Cpu)?;
            let b = crate::randn(&mut rng, n, &Device::Cpu)?;
            let ours = linear_fused_with(
                &x,
                Weights::Plain(&w_t),
                Some(&b),
                None,
                Some(crate::activation::quick_gelu_in_place),
            )?;
            let theirs = crate::activation::quick_gelu_reference(&linear_reference(&x, &w_t, Some(&b), None)?)?;
            let e = close(&ours, &theirs, 1e-4, 1e-4)?;
            assert!(e <= 1.0, "[{m},{k}]x[{k},{n}]: off by {e}x");
        }
        Ok(())
    }

    #[test]
    fn packed_linear_matches_candle_on_tile_and_panel_tails() -> candle::Result<()> {
        let mut rng = StdRng::seed_from_u64(5);
        // Token counts around the 6-row tile, feature counts around the 64-column panel, K not a multiple
        // of the 4-step unroll or of the 768-row reduction block, and ViT-B/32's fc2.
        for (m, k, n) in
            [(1, 1, 1), (5, 7, 63), (7, 13, 65), (13, 33, 130), (150, 3072, 768), (6, 4, 64), (9, 1001, 70)]
        {
            let x = crate::randn(&mut rng, (m, k), &Device::Cpu)?;
            let w_t = crate::randn(&mut rng, (k, n), &Device::Cpu)?;
            let Some(packed) = PackedWeight::pack(&w_t)? else {
                assert!(!crate::packed::available());
                return Ok(());
            };
            let b = crate::randn(&mut rng, n, &Device::Cpu)?;
            let r = crate::randn(&mut rng, (m, n), &Device::Cpu)?;
            // Both sum K products in f32, in different orders: rounding grows like sqrt(K).
            let tol = 1e-4 * (k as f32 / 256.0).sqrt().max(1.0);
            for (bias, residual) in [(None, None), (Some(&b), None), (None, Some(&r)), (Some(&b), Some(&r))] {
                let ours = linear_packed(&x, &packed, bias, residual, false)?;
                let theirs = linear_reference(&x, &w_t, bias, residual)?;
                let e = close(&ours, &theirs, tol, tol)?;
                assert!(
                    e <= 1.0,
                    "[{m},{k}]x[{k},{n}] bias {} residual {}: off by {e}x",
                    bias.is_some(),
                    residual.is_some()
                );
            }
            let ours = linear_packed(&x, &packed, Some(&b), None, true)?;
            let theirs = crate::activation::quick_gelu_reference(&linear_reference(&x, &w_t, Some(&b), None)?)?;
            assert!(close(&ours, &theirs, tol, tol)? <= 1.0, "[{m},{k}]x[{k},{n}] with quick GELU");
        }
        let x = Tensor::ones((2, 3), candle::DType::F32, &Device::Cpu)?;
        if let Some(packed) = PackedWeight::pack(&Tensor::ones((4, 5), candle::DType::F32, &Device::Cpu)?)? {
            assert!(linear_packed(&x, &packed, None, None, false)
                .unwrap_err()
                .to_string()
                .contains("weight is [4, 5]"));
        }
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
