//! FiLM conditioning: `x * scale + bias` with per-sample, per-channel `scale` and `bias`.
//!
//! Composed, the backward reduces the broadcast gradients with two full-size temporaries; fused it is one
//! pass writing `dx` and the per-row sums `dscale = sum(g * x)`, `dbias = sum(g)` together.

use candle_core::{self as candle, CpuStorage, CustomOp3, Layout, Shape, Tensor};

use crate::cpu::contiguous_f32;
use crate::norm::{dot, par_chunks_acc, par_rows, sum};
use crate::profile::record;
use crate::use_fused;

/// `x` as `B * C` rows of `s` trailing values.
#[derive(Clone, Copy)]
struct Film {
    s: usize,
}

impl CustomOp3 for Film {
    fn name(&self) -> &'static str {
        "falcon-film"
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
        let x = contiguous_f32(s1, l1, "film")?;
        let scale = contiguous_f32(s2, l2, "film")?;
        let bias = contiguous_f32(s3, l3, "film")?;
        let s = self.s;
        let mut out = vec![0f32; x.len()];
        par_rows(&mut out, s, |part, off| {
            for (k, (yr, xr)) in part.chunks_exact_mut(s).zip(x[off..].chunks_exact(s)).enumerate() {
                let (a, b) = (scale[off / s + k], bias[off / s + k]);
                for (y, &v) in yr.iter_mut().zip(xr) {
                    *y = v * a + b;
                }
            }
        });
        Ok((CpuStorage::F32(out), l1.shape().clone()))
    }

    fn bwd(
        &self,
        x: &Tensor,
        scale: &Tensor,
        _bias: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> candle::Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let out = x.apply_op3_no_bwd(scale, &grad.contiguous()?, &FilmGrad(*self))?;
        let (n, rows) = (x.elem_count(), scale.elem_count());
        let dx = out.narrow(0, 0, n)?.reshape(x.shape())?;
        let dscale = out.narrow(0, n, rows)?.reshape(scale.shape())?;
        let dbias = out.narrow(0, n + rows, rows)?.reshape(scale.shape())?;
        Ok((Some(dx), Some(dscale), Some(dbias)))
    }
}

/// `(x, scale, grad) -> [dx | dscale | dbias]`.
struct FilmGrad(Film);

impl CustomOp3 for FilmGrad {
    fn name(&self) -> &'static str {
        "falcon-film-grad"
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
        let x = contiguous_f32(s1, l1, "film-grad")?;
        let scale = contiguous_f32(s2, l2, "film-grad")?;
        let g = contiguous_f32(s3, l3, "film-grad")?;
        let (s, n, rows) = (self.0.s, x.len(), scale.len());
        let mut out = vec![0f32; n + 2 * rows];
        let (dx, sums) = out.split_at_mut(n);
        // Each thread owns whole rows, so its accumulator only gets its own rows' sums (the rest stays 0).
        par_chunks_acc(dx, s, sums, |part, off, acc| {
            let (dscale, dbias) = acc.split_at_mut(rows);
            for (k, ((dr, xr), gr)) in
                part.chunks_exact_mut(s).zip(x[off..].chunks_exact(s)).zip(g[off..].chunks_exact(s)).enumerate()
            {
                let r = off / s + k;
                for (d, &gv) in dr.iter_mut().zip(gr) {
                    *d = gv * scale[r];
                }
                dscale[r] = dot(gr, xr);
                dbias[r] = sum(gr);
            }
        });
        Ok((CpuStorage::F32(out), Shape::from(n + 2 * rows)))
    }
}

/// `x [B, C, ...]`, `scale`/`bias` `[B, C]` -> `x * scale + bias` broadcast over the trailing axes.
pub fn film(x: &Tensor, scale: &Tensor, bias: &Tensor) -> candle::Result<Tensor> {
    record("film", &[x.dims(), scale.dims(), bias.dims()], &[]);
    if !(use_fused(x) && use_fused(scale) && use_fused(bias)) {
        return film_reference(x, scale, bias);
    }
    let (b, c) = scale.dims2()?;
    if x.rank() < 2 || x.dims()[..2] != [b, c] || bias.dims() != [b, c] {
        candle::bail!("film: x {:?}, scale {:?}, bias {:?} do not match", x.dims(), scale.dims(), bias.dims());
    }
    let op = Film { s: x.dims()[2..].iter().product() };
    x.contiguous()?.apply_op3(&scale.contiguous()?, &bias.contiguous()?, op)
}

/// The composed reference: two broadcast ops.
pub fn film_reference(x: &Tensor, scale: &Tensor, bias: &Tensor) -> candle::Result<Tensor> {
    let (b, c) = scale.dims2()?;
    let mut shape = vec![1usize; x.rank()];
    shape[0] = b;
    shape[1] = c;
    x.broadcast_mul(&scale.reshape(shape.as_slice())?)?.broadcast_add(&bias.reshape(shape.as_slice())?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::activation::tests::check;
    use crate::randn;
    use candle_core::Device;
    use rand::{rngs::StdRng, SeedableRng};

    #[test]
    fn fused_film_matches_reference() -> candle::Result<()> {
        let mut rng = StdRng::seed_from_u64(5);
        let dev = Device::Cpu;
        for shape in [vec![2, 7], vec![2, 7, 1], vec![3, 7, 13], vec![2, 5, 7, 7], vec![32, 64, 600]] {
            let x = randn(&mut rng, shape.as_slice(), &dev)?;
            let scale = randn(&mut rng, (shape[0], shape[1]), &dev)?;
            let bias = randn(&mut rng, (shape[0], shape[1]), &dev)?;
            let f = |t: &[Tensor]| film(&t[0], &t[1], &t[2]);
            let r = |t: &[Tensor]| film_reference(&t[0], &t[1], &t[2]);
            check(&format!("film {shape:?}"), &f, &r, &[x, scale, bias], 1e-4, 1e-5)?;
        }
        // Non-contiguous x ([B, T, C] transposed to [B, C, T]) and scale ([C, B] transposed).
        let x = randn(&mut rng, (3, 13, 7), &dev)?;
        let scale = randn(&mut rng, (7, 3), &dev)?;
        let bias = randn(&mut rng, (3, 7), &dev)?;
        let f = |t: &[Tensor]| film(&t[0].transpose(1, 2)?, &t[1].t()?, &t[2]);
        let r = |t: &[Tensor]| film_reference(&t[0].transpose(1, 2)?, &t[1].t()?, &t[2]);
        check("film transposed", &f, &r, &[x, scale, bias], 1e-4, 1e-5)
    }
}
