//! Inference weights packed once into 64-feature panels, and the AVX-512 microkernel that multiplies by them
//! while it prefetches the next panel.
//!
//! A frozen model's linear (CLIP's 88 M weights) streams every weight from memory once per forward. The gemm
//! crate packs its weight blocks on every call and then computes on them, so the two cores wait on memory
//! between blocks (about a tenth of a CLIP forward went to its packing loop). Here the weights are packed at
//! load into `[panel][K][64]` (one contiguous stream per panel) and the microkernel, while it computes a
//! 6-token x 64-feature tile from the current panel (in L2), prefetches its share of the next panel, so
//! memory traffic overlaps the arithmetic: 1.07x-1.29x faster than the gemm crate on ViT-B/32's 48 linears
//! over several runs, interleaved, on this 2-core machine (`cargo bench -p falcon-kernels --bench design --
//! packed`). With the weights in cache the microkernel reaches about 146 GFLOP/s on one core against a
//! measured 150 GFLOP/s FMA peak.

use candle_core::{self as candle, Device, Tensor};

use crate::cpu::with_f32;

/// Output features per panel: four 16-lane vectors.
pub const PANEL: usize = 64;
/// Tokens (rows of `x`) per microkernel tile: 6 x 4 accumulators plus 4 weight vectors and a broadcast fit
/// the 32 vector registers.
const TILE_ROWS: usize = 6;
/// Reduction rows per block: the x slice of a block (`m x 768` values, 460 KB for CLIP's 150 tokens) stays in
/// L2 while every panel of the thread passes over it; without blocks fc2 (K = 3072) re-read all of x from L3
/// for every panel and ran about 8% slower than fc1 of the same size.
const BLOCK_K: usize = 768;
/// Floats per cache line.
const LINE: usize = 16;

/// A `[K, N]` weight (`W^T`, as the inference linear takes it) in 64-column panels, each `[K][64]`
/// contiguous and 64-byte aligned, the last zero-padded.
pub struct PackedWeight {
    buf: Vec<f32>,
    /// Floats from `buf`'s start to the first aligned one.
    offset: usize,
    k: usize,
    n: usize,
}

impl std::fmt::Debug for PackedWeight {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "PackedWeight [{}, {}] in {} panels", self.k, self.n, self.panels())
    }
}

/// Whether this CPU runs the packed microkernel (AVX-512F, detected at run time).
pub fn available() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::is_x86_feature_detected!("avx512f")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

impl PackedWeight {
    /// Packs an f32 CPU `w_t [K, N]`; `None` where the microkernel cannot run (no AVX-512, other devices
    /// or dtypes), and the caller keeps the plain tensor.
    pub fn pack(w_t: &Tensor) -> candle::Result<Option<Self>> {
        if !available() || !crate::fusable(w_t) {
            return Ok(None);
        }
        let (k, n) = w_t.dims2()?;
        with_f32(&w_t.contiguous()?, "packed linear", |w| Some(Self::from_fn(k, n, |kk, col| w[kk * n + col])))
    }

    /// [`PackedWeight::pack`] from PyTorch's `[N, K]` layout (`[out, in]`), without the transposed copy
    /// (candle's strided transpose of CLIP's weights took longer than loading them).
    pub fn pack_out_in(weight: &Tensor) -> candle::Result<Option<Self>> {
        if !available() || !crate::fusable(weight) {
            return Ok(None);
        }
        let (n, k) = weight.dims2()?;
        with_f32(&weight.contiguous()?, "packed linear", |w| Some(Self::from_fn(k, n, |kk, col| w[col * k + kk])))
    }

    /// Panels of the `[K, N]` matrix whose value at `(kk, col)` is `value(kk, col)`.
    fn from_fn(k: usize, n: usize, value: impl Fn(usize, usize) -> f32) -> Self {
        let panels = n.div_ceil(PANEL);
        let mut buf = vec![0f32; panels * k * PANEL + LINE];
        let offset = (LINE - (buf.as_ptr() as usize / 4) % LINE) % LINE;
        for p in 0..panels {
            let cols = PANEL.min(n - p * PANEL);
            for kk in 0..k {
                let to = offset + (p * k + kk) * PANEL;
                for (c, v) in buf[to..to + cols].iter_mut().enumerate() {
                    *v = value(kk, p * PANEL + c);
                }
            }
        }
        Self { buf, offset, k, n }
    }

    /// `(K, N)`.
    pub fn dims(&self) -> (usize, usize) {
        (self.k, self.n)
    }

    pub fn panels(&self) -> usize {
        self.n.div_ceil(PANEL)
    }

    /// Back to a `[K, N]` tensor (for the composed path: gradients through the input, benchmarks).
    pub fn unpack(&self, device: &Device) -> candle::Result<Tensor> {
        let (k, n) = (self.k, self.n);
        let mut w = vec![0f32; k * n];
        for p in 0..self.panels() {
            let cols = PANEL.min(n - p * PANEL);
            for kk in 0..k {
                w[kk * n + p * PANEL..][..cols].copy_from_slice(&self.panel_slice(p)[kk * PANEL..][..cols]);
            }
        }
        Tensor::from_vec(w, (k, n), device)
    }

    fn panel_slice(&self, p: usize) -> &[f32] {
        &self.buf[self.offset + p * self.k * PANEL..][..self.k * PANEL]
    }

    /// `dst [m, N] += x [m, K] @ W` over output columns of panels `p0..p1`.
    ///
    /// # Safety
    /// `dst` must be valid for `m` rows of `N` initialised values at row stride `N`, with no other thread
    /// touching columns `p0 * 64 .. min(p1 * 64, N)`; `x` must hold `m * K` values. Only call when
    /// [`available`].
    pub(crate) unsafe fn multiply_panels(&self, dst: *mut f32, x: &[f32], m: usize, p0: usize, p1: usize) {
        assert!(x.len() >= m * self.k && p1 <= self.panels(), "packed linear: operands smaller than the shapes");
        #[cfg(target_arch = "x86_64")]
        // SAFETY: the caller's contract; AVX-512F was detected at pack time.
        unsafe {
            avx512::multiply_panels(self, dst, x, m, p0, p1)
        }
        #[cfg(not(target_arch = "x86_64"))]
        {
            let _ = (dst, p0);
            unreachable!("PackedWeight::pack returns None without AVX-512");
        }
    }
}

#[cfg(target_arch = "x86_64")]
mod avx512 {
    use std::arch::x86_64::*;

    use super::{PackedWeight, BLOCK_K, LINE, PANEL, TILE_ROWS};

    /// One `R x 64` tile: `dst[r][0..64] += sum_k x[r][k] * panel[k][0..64]`, columns past `mask`'s set
    /// lanes left untouched. Every fourth `k` it prefetches the next of `prefetch_lines` cache lines from
    /// `prefetch` into L2 (the next panel's share of this tile).
    #[target_feature(enable = "avx512f")]
    #[allow(clippy::too_many_arguments)]
    unsafe fn tile<const R: usize>(
        k: usize,
        panel: *const f32,
        x: *const f32,
        ldx: usize,
        dst: *mut f32,
        ld_dst: usize,
        mask: [__mmask16; 4],
        prefetch: *const f32,
        prefetch_lines: usize,
    ) {
        // SAFETY (whole body): pointers as the caller's contract in `multiply_panels`; the panel is
        // 64-byte aligned with K x 64 values, x has R rows of K at stride ldx, dst R rows of the masked
        // columns at stride ld_dst. Prefetches never fault.
        unsafe {
            let mut acc = [[_mm512_setzero_ps(); 4]; R];
            for (r, row) in acc.iter_mut().enumerate() {
                for (c, a) in row.iter_mut().enumerate() {
                    *a = _mm512_maskz_loadu_ps(mask[c], dst.add(r * ld_dst + c * 16));
                }
            }
            macro_rules! step {
                ($kk:expr) => {{
                    let w = panel.add($kk * PANEL);
                    let w = [
                        _mm512_load_ps(w),
                        _mm512_load_ps(w.add(16)),
                        _mm512_load_ps(w.add(32)),
                        _mm512_load_ps(w.add(48)),
                    ];
                    for (r, row) in acc.iter_mut().enumerate() {
                        let b = _mm512_set1_ps(*x.add(r * ldx + $kk));
                        for (a, w) in row.iter_mut().zip(w) {
                            *a = _mm512_fmadd_ps(w, b, *a);
                        }
                    }
                }};
            }
            let (mut kk, mut fetched) = (0, 0);
            while kk + 4 <= k {
                step!(kk);
                step!(kk + 1);
                step!(kk + 2);
                step!(kk + 3);
                if fetched < prefetch_lines {
                    _mm_prefetch::<_MM_HINT_T1>(prefetch.add(fetched * LINE) as *const i8);
                    fetched += 1;
                }
                kk += 4;
            }
            while kk < k {
                step!(kk);
                kk += 1;
            }
            for (r, row) in acc.iter().enumerate() {
                for (c, a) in row.iter().enumerate() {
                    _mm512_mask_storeu_ps(dst.add(r * ld_dst + c * 16), mask[c], *a);
                }
            }
        }
    }

    /// Lanes of the four vectors of a panel with `cols` valid columns.
    fn masks(cols: usize) -> [__mmask16; 4] {
        std::array::from_fn(|c| {
            let valid = cols.saturating_sub(c * 16).min(16);
            if valid == 16 {
                0xffff
            } else {
                ((1u32 << valid) - 1) as __mmask16
            }
        })
    }

    /// See [`PackedWeight::multiply_panels`]: reduction block by block, then panel by panel and tile by tile;
    /// each tile prefetches an equal share of the block that comes next so that it is in L2 when its turn
    /// comes.
    #[target_feature(enable = "avx512f")]
    pub(super) unsafe fn multiply_panels(w: &PackedWeight, dst: *mut f32, x: &[f32], m: usize, p0: usize, p1: usize) {
        let (k, n) = (w.k, w.n);
        let kc = BLOCK_K.min(k).max(1);
        let blocks = k.div_ceil(kc);
        let tiles = m.div_ceil(TILE_ROWS);
        let block_lines = |kb: usize| kb * PANEL / LINE;
        for blk in 0..blocks {
            let (k0, kb) = (blk * kc, kc.min(k - blk * kc));
            let per_tile = block_lines(kb).div_ceil(tiles.max(1));
            for p in p0..p1 {
                let panel = unsafe { w.panel_slice(p).as_ptr().add(k0 * PANEL) };
                // The block that comes next: the same rows of the next panel, or the next rows of the first.
                let (next, next_rows) = if p + 1 < p1 {
                    (unsafe { w.panel_slice(p + 1).as_ptr().add(k0 * PANEL) }, kb)
                } else if blk + 1 < blocks {
                    (unsafe { w.panel_slice(p0).as_ptr().add((k0 + kc) * PANEL) }, kc.min(k - k0 - kc))
                } else {
                    (panel, 0)
                };
                let next_lines = block_lines(next_rows);
                let mask = masks(PANEL.min(n - p * PANEL));
                for t in 0..tiles {
                    let rows = TILE_ROWS.min(m - t * TILE_ROWS);
                    let first_line = (t * per_tile).min(next_lines);
                    let prefetch_lines = per_tile.min(next_lines - first_line);
                    // SAFETY: rows t*6.. of x and dst, columns of panel p, reduction k0..k0+kb (the caller's
                    // contract); the prefetch pointer stays inside the next block.
                    unsafe {
                        let (xs, ds, pf) = (
                            x.as_ptr().add(t * TILE_ROWS * k + k0),
                            dst.add(t * TILE_ROWS * n + p * PANEL),
                            next.add(first_line * LINE),
                        );
                        match rows {
                            6 => tile::<6>(kb, panel, xs, k, ds, n, mask, pf, prefetch_lines),
                            5 => tile::<5>(kb, panel, xs, k, ds, n, mask, pf, prefetch_lines),
                            4 => tile::<4>(kb, panel, xs, k, ds, n, mask, pf, prefetch_lines),
                            3 => tile::<3>(kb, panel, xs, k, ds, n, mask, pf, prefetch_lines),
                            2 => tile::<2>(kb, panel, xs, k, ds, n, mask, pf, prefetch_lines),
                            _ => tile::<1>(kb, panel, xs, k, ds, n, mask, pf, prefetch_lines),
                        }
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{rngs::StdRng, SeedableRng};

    #[test]
    fn packing_round_trips_and_refuses_what_it_cannot_run() -> candle::Result<()> {
        let mut rng = StdRng::seed_from_u64(1);
        for (k, n) in [(1, 1), (3, 64), (5, 65), (17, 130)] {
            let w = crate::randn(&mut rng, (k, n), &Device::Cpu)?;
            let from_out_in = PackedWeight::pack_out_in(&w.t()?)?;
            match (PackedWeight::pack(&w)?, from_out_in) {
                (Some(p), Some(q)) => {
                    assert_eq!(p.dims(), (k, n));
                    assert_eq!(p.unpack(&Device::Cpu)?.to_vec2::<f32>()?, w.to_vec2::<f32>()?);
                    assert_eq!(p.buf[p.offset..].as_ptr() as usize % 64, 0, "panels are cache-line aligned");
                    let values = |w: &PackedWeight| w.buf[w.offset..][..w.panels() * k * PANEL].to_vec();
                    assert_eq!(values(&p), values(&q), "both layouts pack alike");
                }
                (None, None) => assert!(!available()),
                _ => panic!("one layout packed and the other not"),
            }
        }
        let f64_weight = Tensor::zeros((4, 4), candle::DType::F64, &Device::Cpu)?;
        assert!(PackedWeight::pack(&f64_weight)?.is_none());
        Ok(())
    }
}
