//! Normalisations: GroupNorm over `[B, C, ...]` and LayerNorm over the last axis, both with affine terms.
//!
//! The composed versions are ~8 tensor passes forward and many more backward; the fused ones make 2-3 passes
//! over each group (row) forward and 3 backward, recomputing mean and variance (two-pass, f32) rather than
//! saving them. The backward writes `dx`, `dgamma` and `dbeta` in one op whose output is the three concatenated.

use candle_core::{self as candle, CpuStorage, CustomOp3, Layout, Shape, Tensor, D};

use crate::activation::with_simd;
use crate::cpu::{contiguous_f32, par_chunks, par_map, threads, PAR_MIN};
use crate::profile::record;
use crate::use_fused;

const LANES: usize = 16;

/// `sum(a)` with 16 independent accumulators, so the loop vectorises (a single f32 sum cannot be reordered).
#[inline(always)]
pub(crate) fn sum(a: &[f32]) -> f32 {
    let mut acc = [0f32; LANES];
    let chunks = a.chunks_exact(LANES);
    let tail: f32 = chunks.remainder().iter().sum();
    for c in chunks {
        for i in 0..LANES {
            acc[i] += c[i];
        }
    }
    acc.iter().sum::<f32>() + tail
}

/// `sum(a * b)`, vectorised like [`sum`].
#[inline(always)]
pub(crate) fn dot(a: &[f32], b: &[f32]) -> f32 {
    let mut acc = [0f32; LANES];
    let (ca, cb) = (a.chunks_exact(LANES), b.chunks_exact(LANES));
    let tail: f32 = ca.remainder().iter().zip(cb.remainder()).map(|(x, y)| x * y).sum();
    for (x, y) in ca.zip(cb) {
        for i in 0..LANES {
            acc[i] += x[i] * y[i];
        }
    }
    acc.iter().sum::<f32>() + tail
}

/// `sum((a - m)^2)`, the second pass of a two-pass variance.
#[inline(always)]
fn sum_sq_dev(a: &[f32], m: f32) -> f32 {
    let mut acc = [0f32; LANES];
    let chunks = a.chunks_exact(LANES);
    let tail: f32 = chunks.remainder().iter().map(|x| (x - m) * (x - m)).sum();
    for c in chunks {
        for i in 0..LANES {
            acc[i] += (c[i] - m) * (c[i] - m);
        }
    }
    acc.iter().sum::<f32>() + tail
}

/// `(sum(g), sum(g * (x - m)))` in one pass.
#[inline(always)]
fn sum_and_dot_dev(g: &[f32], x: &[f32], m: f32) -> (f32, f32) {
    let (mut a, mut b) = ([0f32; LANES], [0f32; LANES]);
    let (cg, cx) = (g.chunks_exact(LANES), x.chunks_exact(LANES));
    let (mut ta, mut tb) = (0f32, 0f32);
    for (gv, xv) in cg.remainder().iter().zip(cx.remainder()) {
        ta += gv;
        tb += gv * (xv - m);
    }
    for (gc, xc) in cg.zip(cx) {
        for i in 0..LANES {
            a[i] += gc[i];
            b[i] += gc[i] * (xc[i] - m);
        }
    }
    (a.iter().sum::<f32>() + ta, b.iter().sum::<f32>() + tb)
}

/// Below this many output values the fused kernels stay on the calling thread: they take 1-5 ns a value, and
/// handing a part to a pooled thread costs about 10 us on an idle machine and more when the cores are busy.
const PAR_MIN_FUSED: usize = 1 << 17;

/// `cpu::par_chunks` with the fused kernels' higher threshold ([`PAR_MIN_FUSED`]).
pub(crate) fn par_rows(out: &mut [f32], unit: usize, f: impl Fn(&mut [f32], usize) + Sync) {
    if out.len() < PAR_MIN_FUSED.max(PAR_MIN) {
        f(out, 0)
    } else if unit == 1 {
        par_map(out, f)
    } else {
        par_chunks(out, unit, f)
    }
}

/// Like [`par_rows`], but every thread also gets its own zeroed accumulator of `acc.len()` values
/// (per-channel gradient sums), added into `acc` at the end.
pub(crate) fn par_chunks_acc(
    out: &mut [f32],
    unit: usize,
    acc: &mut [f32],
    f: impl Fn(&mut [f32], usize, &mut [f32]) + Sync,
) {
    let (threads, unit) = (threads(), unit.max(1));
    if out.len() < PAR_MIN_FUSED.max(PAR_MIN) || threads < 2 || out.len() <= unit {
        f(out, 0, acc);
        return;
    }
    let chunk = (out.len() / unit).div_ceil(threads) * unit;
    let n = acc.len();
    let partials = crate::cpu::par_parts(out, chunk, |i, part| {
        let mut a = vec![0f32; n];
        f(part, i * chunk, &mut a);
        a
    });
    for p in partials {
        for (a, v) in acc.iter_mut().zip(p) {
            *a += v;
        }
    }
}

/// Split the `[dx | dgamma | dbeta]` output of a fused norm backward into its three tensors.
fn split_grads(out: Tensor, x: &Tensor, c: usize) -> candle::Result<(Tensor, Tensor, Tensor)> {
    let n = x.elem_count();
    let dx = out.narrow(0, 0, n)?.reshape(x.shape())?;
    Ok((dx, out.narrow(0, n, c)?, out.narrow(0, n + c, c)?))
}

/// Mean and `1 / sqrt(var + eps)` of one group or row.
#[inline(always)]
fn stats(x: &[f32], eps: f32) -> (f32, f32) {
    let n = x.len() as f32;
    let mean = sum(x) / n;
    (mean, 1.0 / (sum_sq_dev(x, mean) / n + eps).sqrt())
}

/// `x [B, C, S]` as seen by the kernels: `(channels, groups, spatial)`.
#[derive(Clone, Copy)]
struct GroupNormOp {
    c: usize,
    groups: usize,
    s: usize,
    eps: f32,
}

impl CustomOp3 for GroupNormOp {
    fn name(&self) -> &'static str {
        "falcon-group-norm"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> candle::Result<(CpuStorage, Shape)> {
        let x = contiguous_f32(s1, l1, "group_norm")?;
        let gamma = contiguous_f32(s2, l2, "group_norm")?;
        let beta = contiguous_f32(s3, l3, "group_norm")?;
        let Self { c, groups, s, eps } = *self;
        let cpg = c / groups;
        let gs = cpg * s;
        let mut out = vec![0f32; x.len()];
        par_rows(&mut out, gs, |part, off| {
            with_simd(|| {
                for (k, yg) in part.chunks_exact_mut(gs).enumerate() {
                    let gi = off / gs + k;
                    let xg = &x[gi * gs..(gi + 1) * gs];
                    let (mean, rstd) = stats(xg, eps);
                    let c0 = (gi % groups) * cpg;
                    for (j, (yc, xc)) in yg.chunks_exact_mut(s).zip(xg.chunks_exact(s)).enumerate() {
                        let (a, b) = (rstd * gamma[c0 + j], beta[c0 + j]);
                        for (y, &v) in yc.iter_mut().zip(xc) {
                            *y = (v - mean) * a + b;
                        }
                    }
                }
            })
        });
        Ok((CpuStorage::F32(out), l1.shape().clone()))
    }

    fn bwd(
        &self,
        x: &Tensor,
        gamma: &Tensor,
        _beta: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> candle::Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let out = x.apply_op3_no_bwd(gamma, &grad.contiguous()?, &GroupNormGrad(*self))?;
        let (dx, dgamma, dbeta) = split_grads(out, x, self.c)?;
        Ok((Some(dx), Some(dgamma), Some(dbeta)))
    }
}

/// `(x, gamma, grad) -> [dx | dgamma | dbeta]`.
struct GroupNormGrad(GroupNormOp);

impl CustomOp3 for GroupNormGrad {
    fn name(&self) -> &'static str {
        "falcon-group-norm-grad"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> candle::Result<(CpuStorage, Shape)> {
        let x = contiguous_f32(s1, l1, "group_norm-grad")?;
        let gamma = contiguous_f32(s2, l2, "group_norm-grad")?;
        let g = contiguous_f32(s3, l3, "group_norm-grad")?;
        let GroupNormOp { c, groups, s, eps } = self.0;
        let (cpg, n) = (c / groups, x.len());
        let gs = cpg * s;
        let mut out = vec![0f32; n + 2 * c];
        let (dx, dgb) = out.split_at_mut(n);
        par_chunks_acc(dx, gs, dgb, |part, off, acc| {
            with_simd(|| {
                let (dgamma, dbeta) = acc.split_at_mut(c);
                let mut sg = vec![0f32; cpg]; // per channel: sum g
                let mut sgx = vec![0f32; cpg]; // per channel: sum g * (x - mean)
                for (k, dxg) in part.chunks_exact_mut(gs).enumerate() {
                    let gi = off / gs + k;
                    let (xg, gg) = (&x[gi * gs..(gi + 1) * gs], &g[gi * gs..(gi + 1) * gs]);
                    let (mean, rstd) = stats(xg, eps);
                    let c0 = (gi % groups) * cpg;
                    let (mut m1, mut m2) = (0f32, 0f32);
                    for j in 0..cpg {
                        let range = j * s..(j + 1) * s;
                        (sg[j], sgx[j]) = sum_and_dot_dev(&gg[range.clone()], &xg[range], mean);
                        dbeta[c0 + j] += sg[j];
                        dgamma[c0 + j] += rstd * sgx[j];
                        m1 += gamma[c0 + j] * sg[j];
                        m2 += gamma[c0 + j] * sgx[j];
                    }
                    // dx = rstd * (g gamma - mean(g gamma) - xhat mean(g gamma xhat)), xhat = (x - mean) rstd.
                    let inv_n = 1.0 / gs as f32;
                    let bx = -rstd * rstd * rstd * m2 * inv_n;
                    let c_ = -rstd * m1 * inv_n;
                    for j in 0..cpg {
                        let a = rstd * gamma[c0 + j];
                        let range = j * s..(j + 1) * s;
                        for ((d, &gv), &xv) in dxg[range.clone()].iter_mut().zip(&gg[range.clone()]).zip(&xg[range]) {
                            *d = gv * a + (xv - mean) * bx + c_;
                        }
                    }
                }
            })
        });
        Ok((CpuStorage::F32(out), Shape::from(n + 2 * c)))
    }
}

/// GroupNorm: `x [B, C, ...]`, `num_groups` dividing `C`, `gamma`/`beta` `[C]`.
pub fn group_norm(x: &Tensor, num_groups: usize, gamma: &Tensor, beta: &Tensor, eps: f64) -> candle::Result<Tensor> {
    record("group_norm", &[x.dims(), gamma.dims(), beta.dims()], &[num_groups]);
    if !(use_fused(x) && use_fused(gamma) && use_fused(beta)) {
        return group_norm_reference(x, num_groups, gamma, beta, eps);
    }
    let dims = x.dims();
    if dims.len() < 2 || num_groups == 0 || !dims[1].is_multiple_of(num_groups) {
        candle::bail!("group_norm: {num_groups} groups do not divide the channels of {dims:?}");
    }
    let c = dims[1];
    if gamma.elem_count() != c || beta.elem_count() != c {
        candle::bail!("group_norm: gamma {:?} / beta {:?} do not match {c} channels", gamma.dims(), beta.dims());
    }
    let op = GroupNormOp { c, groups: num_groups, s: dims[2..].iter().product(), eps: eps as f32 };
    x.contiguous()?.apply_op3(&gamma.flatten_all()?.contiguous()?, &beta.flatten_all()?.contiguous()?, op)
}

/// The composed reference (what `candle_nn::GroupNorm` computes).
pub fn group_norm_reference(
    x: &Tensor,
    num_groups: usize,
    gamma: &Tensor,
    beta: &Tensor,
    eps: f64,
) -> candle::Result<Tensor> {
    let dims = x.dims().to_vec();
    if dims.len() < 2 || !dims[1].is_multiple_of(num_groups) {
        candle::bail!("group_norm: {num_groups} groups do not divide the channels of {dims:?}");
    }
    let (b, c) = (dims[0], dims[1]);
    let xg = x.reshape((b, num_groups, ()))?;
    let mean = xg.mean_keepdim(D::Minus1)?;
    let xc = xg.broadcast_sub(&mean)?;
    let var = xc.sqr()?.mean_keepdim(D::Minus1)?;
    let xn = xc.broadcast_div(&(var + eps)?.sqrt()?)?.reshape(dims.as_slice())?;
    let mut affine_shape = vec![1usize; dims.len()];
    affine_shape[1] = c;
    xn.broadcast_mul(&gamma.reshape(affine_shape.as_slice())?)?.broadcast_add(&beta.reshape(affine_shape.as_slice())?)
}

/// LayerNorm over rows of `d` values.
#[derive(Clone, Copy)]
struct LayerNormOp {
    d: usize,
    eps: f32,
}

impl CustomOp3 for LayerNormOp {
    fn name(&self) -> &'static str {
        "falcon-layer-norm"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> candle::Result<(CpuStorage, Shape)> {
        let x = contiguous_f32(s1, l1, "layer_norm")?;
        let gamma = contiguous_f32(s2, l2, "layer_norm")?;
        let beta = contiguous_f32(s3, l3, "layer_norm")?;
        let Self { d, eps } = *self;
        let mut out = vec![0f32; x.len()];
        par_rows(&mut out, d, |part, off| {
            with_simd(|| {
                for (yr, xr) in part.chunks_exact_mut(d).zip(x[off..].chunks_exact(d)) {
                    let (mean, rstd) = stats(xr, eps);
                    for (((y, &v), &ga), &be) in yr.iter_mut().zip(xr).zip(gamma).zip(beta) {
                        *y = (v - mean) * rstd * ga + be;
                    }
                }
            })
        });
        Ok((CpuStorage::F32(out), l1.shape().clone()))
    }

    fn bwd(
        &self,
        x: &Tensor,
        gamma: &Tensor,
        _beta: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> candle::Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let out = x.apply_op3_no_bwd(gamma, &grad.contiguous()?, &LayerNormGrad(*self))?;
        let (dx, dgamma, dbeta) = split_grads(out, x, self.d)?;
        Ok((Some(dx), Some(dgamma), Some(dbeta)))
    }
}

/// `(x, gamma, grad) -> [dx | dgamma | dbeta]`.
struct LayerNormGrad(LayerNormOp);

impl CustomOp3 for LayerNormGrad {
    fn name(&self) -> &'static str {
        "falcon-layer-norm-grad"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> candle::Result<(CpuStorage, Shape)> {
        let x = contiguous_f32(s1, l1, "layer_norm-grad")?;
        let gamma = contiguous_f32(s2, l2, "layer_norm-grad")?;
        let g = contiguous_f32(s3, l3, "layer_norm-grad")?;
        let LayerNormOp { d, eps } = self.0;
        let n = x.len();
        let mut out = vec![0f32; n + 2 * d];
        let (dx, dgb) = out.split_at_mut(n);
        par_chunks_acc(dx, d, dgb, |part, off, acc| {
            with_simd(|| {
                let (dgamma, dbeta) = acc.split_at_mut(d);
                let mut gg = vec![0f32; d]; // g * gamma of the current row
                for ((dxr, xr), gr) in
                    part.chunks_exact_mut(d).zip(x[off..].chunks_exact(d)).zip(g[off..].chunks_exact(d))
                {
                    let (mean, rstd) = stats(xr, eps);
                    for ((p, &gv), &ga) in gg.iter_mut().zip(gr).zip(gamma) {
                        *p = gv * ga;
                    }
                    let (s1, s2) = sum_and_dot_dev(&gg, xr, mean);
                    let inv_d = 1.0 / d as f32;
                    let (m1, m2) = (s1 * inv_d, s2 * rstd * inv_d);
                    let iter = dxr.iter_mut().zip(xr).zip(gr).zip(&gg).zip(dgamma.iter_mut()).zip(dbeta.iter_mut());
                    for (((((dv, &xv), &gv), &ggv), dga), dbe) in iter {
                        let xhat = (xv - mean) * rstd;
                        *dv = rstd * (ggv - m1 - xhat * m2);
                        *dga += gv * xhat;
                        *dbe += gv;
                    }
                }
            })
        });
        Ok((CpuStorage::F32(out), Shape::from(n + 2 * d)))
    }
}

/// LayerNorm over the last axis: `gamma`/`beta` `[D]`.
pub fn layer_norm(x: &Tensor, gamma: &Tensor, beta: &Tensor, eps: f64) -> candle::Result<Tensor> {
    record("layer_norm", &[x.dims(), gamma.dims(), beta.dims()], &[]);
    if !(use_fused(x) && use_fused(gamma) && use_fused(beta)) {
        return layer_norm_reference(x, gamma, beta, eps);
    }
    let d = x.dim(D::Minus1)?;
    if gamma.elem_count() != d || beta.elem_count() != d {
        candle::bail!("layer_norm: gamma {:?} / beta {:?} do not match last axis {d}", gamma.dims(), beta.dims());
    }
    let op = LayerNormOp { d, eps: eps as f32 };
    x.contiguous()?.apply_op3(&gamma.flatten_all()?.contiguous()?, &beta.flatten_all()?.contiguous()?, op)
}

/// The composed reference (what `candle_nn::LayerNorm` computes).
pub fn layer_norm_reference(x: &Tensor, gamma: &Tensor, beta: &Tensor, eps: f64) -> candle::Result<Tensor> {
    let mean = x.mean_keepdim(D::Minus1)?;
    let xc = x.broadcast_sub(&mean)?;
    let var = xc.sqr()?.mean_keepdim(D::Minus1)?;
    xc.broadcast_div(&(var + eps)?.sqrt()?)?.broadcast_mul(gamma)?.broadcast_add(beta)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::activation::tests::check;
    use crate::randn;
    use candle_core::Device;
    use rand::{rngs::StdRng, SeedableRng};

    #[test]
    fn fused_group_norm_matches_reference() -> candle::Result<()> {
        let mut rng = StdRng::seed_from_u64(2);
        let dev = Device::Cpu;
        for (shape, groups) in [
            (vec![2, 7, 13], 7),
            (vec![2, 7, 13], 1),
            (vec![3, 6, 1], 2),
            (vec![2, 8, 7, 7], 4),
            (vec![1, 4], 2),
            (vec![2, 64, 9000], 8), // large enough to split over threads
        ] {
            let c = shape[1];
            // Offset and scaled so the statistics are not trivially 0 and 1.
            let x = ((randn(&mut rng, shape.as_slice(), &dev)? * 2.5)? + 3.0)?;
            let gamma = randn(&mut rng, c, &dev)?;
            let beta = randn(&mut rng, c, &dev)?;
            let f = |t: &[Tensor]| group_norm(&t[0], groups, &t[1], &t[2], 1e-5);
            let r = |t: &[Tensor]| group_norm_reference(&t[0], groups, &t[1], &t[2], 1e-5);
            // dgamma/dbeta sum B * S values: allow the f32 rounding of that sum (either side) in absolute terms.
            let atol = 1e-5 * ((shape[0] * x.elem_count() / c) as f32).sqrt();
            check(&format!("group_norm {shape:?}/{groups}"), &f, &r, &[x, gamma, beta], 1e-4, atol.max(1e-4))?;
        }
        // Non-contiguous: x stored as [B, 13, 7] and transposed to [B, 7, 13].
        let x = randn(&mut rng, (2, 13, 7), &dev)?;
        let (gamma, beta) = (randn(&mut rng, 7, &dev)?, randn(&mut rng, 7, &dev)?);
        let f = |t: &[Tensor]| group_norm(&t[0].transpose(1, 2)?, 7, &t[1], &t[2], 1e-5);
        let r = |t: &[Tensor]| group_norm_reference(&t[0].transpose(1, 2)?, 7, &t[1], &t[2], 1e-5);
        check("group_norm transposed", &f, &r, &[x, gamma, beta], 1e-4, 1e-4)
    }

    #[test]
    fn fused_layer_norm_matches_reference() -> candle::Result<()> {
        let mut rng = StdRng::seed_from_u64(3);
        let dev = Device::Cpu;
        for shape in [vec![5, 1], vec![4, 3], vec![2, 7, 77], vec![3, 769], vec![3, 50, 768], vec![1400, 769]] {
            let d = *shape.last().unwrap();
            let x = ((randn(&mut rng, shape.as_slice(), &dev)? * 2.5)? - 1.0)?;
            let gamma = randn(&mut rng, d, &dev)?;
            let beta = randn(&mut rng, d, &dev)?;
            let f = |t: &[Tensor]| layer_norm(&t[0], &t[1], &t[2], 1e-5);
            let r = |t: &[Tensor]| layer_norm_reference(&t[0], &t[1], &t[2], 1e-5);
            // D = 1 has a zero normalised value; its gradients are pure rounding, so only an absolute check.
            let atol = if d == 1 { 1e-2 } else { 1e-4 };
            check(&format!("layer_norm {shape:?}"), &f, &r, &[x, gamma, beta], 1e-4, atol)?;
        }
        let x = randn(&mut rng, (77, 6), &dev)?;
        let (gamma, beta) = (randn(&mut rng, 77, &dev)?, randn(&mut rng, 77, &dev)?);
        let f = |t: &[Tensor]| layer_norm(&t[0].t()?, &t[1], &t[2], 1e-5);
        let r = |t: &[Tensor]| layer_norm_reference(&t[0].t()?, &t[1], &t[2], 1e-5);
        check("layer_norm transposed", &f, &r, &[x, gamma, beta], 1e-4, 1e-4)
    }
}
