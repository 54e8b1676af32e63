//! Inference multi-head self-attention straight from a fused `qkv` projection, without head permutes.
//!
//! The composed version reshapes `[B*S, 3D]` to `[3, B, H, S, dh]` and back with two strided copies
//! (candle's `copy_strided_src`, single-threaded: about 16% of a CLIP ViT-B/32 forward) around two batched
//! matmuls. Here each `(image, head)` pair multiplies strided views of `qkv` in place with the gemm crate, runs
//! the softmax on its `S x S` scores and writes its context columns straight into the `[B*S, D]` output. Pairs
//! are split over the threads. Forward only; with gradients tracked the composed ops run.

use candle_core::{self as candle, Tensor};
use gemm::{gemm, Parallelism};

use crate::cpu::{par_run, threads, with_f32, SendPtr};
use crate::profile::record;
use crate::softmax::softmax_rows;
use crate::use_fused;

/// `qkv [B*S, 3D]` (q, k, v side by side; q already scaled by `head_dim^-0.5`), `mask [S, S]` added to the
/// scores (the text tower's causal mask) -> context `[B*S, D]`, heads side by side.
pub fn self_attention(qkv: &Tensor, b: usize, s: usize, heads: usize, mask: Option<&Tensor>) -> candle::Result<Tensor> {
    record("attention", &[qkv.dims()], &[b, s, heads]);
    let tracked = qkv.track_op() || mask.is_some_and(|m| m.track_op());
    if use_fused(qkv) && mask.is_none_or(use_fused) && !tracked {
        self_attention_fused(qkv, b, s, heads, mask)
    } else {
        self_attention_reference(qkv, b, s, heads, mask)
    }
}

fn check_dims(qkv: &Tensor, b: usize, s: usize, heads: usize, mask: Option<&Tensor>) -> candle::Result<(usize, usize)> {
    let (rows, three_d) = qkv.dims2()?;
    if rows != b * s || three_d % 3 != 0 || heads == 0 || (three_d / 3) % heads != 0 {
        candle::bail!(
            "attention: qkv is [{rows}, {three_d}], expected [{b} * {s}, 3 * D] with D divisible by {heads} heads"
        );
    }
    if let Some(m) = mask {
        if m.dims() != [s, s] {
            candle::bail!("attention: mask is {:?}, expected [{s}, {s}]", m.dims());
        }
    }
    let d = three_d / 3;
    Ok((d, d / heads))
}

/// The composed reference: permute to heads, batched matmuls, candle-side softmax input, permute back.
pub fn self_attention_reference(
    qkv: &Tensor,
    b: usize,
    s: usize,
    heads: usize,
    mask: Option<&Tensor>,
) -> candle::Result<Tensor> {
    let (_d, dh) = check_dims(qkv, b, s, heads, mask)?;
    let h = heads;
    let qkv = qkv.reshape((b, s, 3, h, dh))?.permute((2, 0, 3, 1, 4))?.contiguous()?;
    let q = qkv.get(0)?.reshape((b * h, s, dh))?;
    let k_t = qkv.get(1)?.reshape((b * h, s, dh))?.t()?;
    let v = qkv.get(2)?.reshape((b * h, s, dh))?;
    let scores = q.matmul(&k_t)?;
    let scores = match mask {
        Some(m) => scores.broadcast_add(m)?,
        None => scores,
    };
    let probs = crate::softmax_last_dim(&scores)?;
    let ctx = probs.matmul(&v)?; // [B*H, S, dh]
    ctx.reshape((b, h, s, dh))?.transpose(1, 2)?.reshape((b * s, h * dh))
}

fn self_attention_fused(
    qkv: &Tensor,
    b: usize,
    s: usize,
    heads: usize,
    mask: Option<&Tensor>,
) -> candle::Result<Tensor> {
    let (d, dh) = check_dims(qkv, b, s, heads, mask)?;
    let qkv = qkv.contiguous()?;
    let mask = mask.map(|m| m.contiguous()).transpose()?;
    let mut out = vec![0f32; b * s * d];
    // Every thread writes only the rows/columns of its own (image, head) pairs.
    let out_ptr = SendPtr(out.as_mut_ptr());
    let pairs = b * heads;
    with_f32(&qkv, "attention", |qkv| -> candle::Result<()> {
        let mask_vals = match &mask {
            Some(m) => Some(with_f32(m, "attention", |m| m.to_vec())?),
            None => None,
        };
        let run = |range: std::ops::Range<usize>| {
            let (mut scores, mut probs) = (vec![0f32; s * s], vec![0f32; s * s]);
            for pair in range {
                let (img, head) = (pair / heads, pair % heads);
                let base = img * s * 3 * d + head * dh;
                // SAFETY: the views lie inside qkv ([B*S, 3D]) and out ([B*S, D]); each pair writes only its
                // own S rows x dh columns of out.
                unsafe {
                    // scores = q [S, dh] @ k^T [dh, S]
                    gemm(
                        s,
                        s,
                        dh,
                        scores.as_mut_ptr(),
                        1,
                        s as isize,
                        false,
                        qkv.as_ptr().add(base),
                        1,
                        (3 * d) as isize,
                        qkv.as_ptr().add(base + d),
                        (3 * d) as isize,
                        1,
                        0.0,
                        1.0,
                        false,
                        false,
                        false,
                        Parallelism::None,
                    );
                }
                if let Some(m) = &mask_vals {
                    scores.iter_mut().zip(m).for_each(|(v, m)| *v += m);
                }
                softmax_rows(&mut probs, &scores, s);
                unsafe {
                    // ctx [S, dh] = probs [S, S] @ v [S, dh], written into out's columns of this head
                    gemm(
                        s,
                        dh,
                        s,
                        out_ptr.get().wrapping_add(img * s * d + head * dh),
                        1,
                        d as isize,
                        false,
                        probs.as_ptr(),
                        1,
                        s as isize,
                        qkv.as_ptr().add(base + 2 * d),
                        1,
                        (3 * d) as isize,
                        0.0,
                        1.0,
                        false,
                        false,
                        false,
                        Parallelism::None,
                    );
                }
            }
        };
        let n_threads = threads().min(pairs).max(1);
        let per = pairs.div_ceil(n_threads);
        par_run(n_threads, |t| run(t * per..((t + 1) * per).min(pairs)));
        Ok(())
    })??;
    Tensor::from_vec(out, (b * s, d), qkv.device())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::activation::tests::close;
    use crate::{with_mode, Mode};
    use candle_core::Device;
    use rand::{rngs::StdRng, SeedableRng};

    #[test]
    fn fused_attention_matches_composed() -> candle::Result<()> {
        let mut rng = StdRng::seed_from_u64(5);
        for (b, s, heads, dh, masked) in
            [(1, 1, 1, 1, false), (3, 50, 12, 64, false), (2, 7, 3, 5, true), (5, 77, 8, 64, true)]
        {
            let d = heads * dh;
            let qkv = crate::randn(&mut rng, (b * s, 3 * d), &Device::Cpu)?;
            let causal: Vec<f32> = (0..s * s).map(|i| if i % s > i / s { f32::NEG_INFINITY } else { 0.0 }).collect();
            let mask = Tensor::from_vec(causal, (s, s), &Device::Cpu)?;
            let mask = masked.then_some(&mask);
            let ours = self_attention_fused(&qkv, b, s, heads, mask)?;
            // Composed mode: the reference's softmax is candle's too.
            let theirs = with_mode(Mode::Composed, || self_attention_reference(&qkv, b, s, heads, mask))?;
            // The public entry point in each mode, which picks the path itself.
            for m in Mode::BOTH {
                let y = with_mode(m, || self_attention(&qkv, b, s, heads, mask))?;
                let e = close(&y, &theirs, 1e-4, 1e-5)?;
                assert!(e <= 1.0, "self_attention in {} mode, b {b} s {s} heads {heads}: off by {e}x", m.name());
            }
            let e = close(&ours, &theirs, 1e-4, 1e-5)?;
            assert!(e <= 1.0, "b {b} s {s} heads {heads} dh {dh} mask {masked}: off by {e}x");
        }
        Ok(())
    }

    #[test]
    fn bad_shapes_are_refused() -> candle::Result<()> {
        let qkv = Tensor::zeros((6, 12), candle::DType::F32, &Device::Cpu)?;
        assert!(self_attention(&qkv, 2, 3, 3, None).unwrap_err().to_string().contains("qkv"));
        let mask = Tensor::zeros((2, 2), candle::DType::F32, &Device::Cpu)?;
        assert!(self_attention(&qkv, 2, 3, 2, Some(&mask)).unwrap_err().to_string().contains("mask"));
        assert_eq!(self_attention(&qkv, 2, 3, 2, None)?.dims(), [6, 4]);
        Ok(())
    }
}
