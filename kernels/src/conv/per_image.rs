//! Convolution one image at a time, the batch split over threads.
//!
//! The batched layout unfolds the whole batch into one `cols [C*KH*KW, B*HW]` matrix: for the vision
//! encoder's 3x3 convolutions that is tens of MB written by im2col, read by the gemm, and the same again for
//! the gradient's `dcols` before col2im reads it back (col2im and the memsets were 15-20% of a training step).
//! Per image the same matrices are `[C*KH*KW, HW]`, about 1 MB, and stay in L2 between im2col, the gemm and
//! col2im; the output is written straight into `[B, C_out, HW]`, so no swap either. Each thread runs
//! single-threaded gemms over its images and keeps its own weight and bias gradient sums. When gradients are
//! tracked the forward keeps every image's `cols` for the backward (recomputing them cost more than storing).

use std::mem::MaybeUninit;

use super::{Geom, RowPlan};
use crate::cpu::{as_uninit, assume_init, filled_by, gemm_into, par_chunks, par_parts, par_ranges, threads, Operand};

/// Output positions per image from which the per-image gemms are efficient enough to win.
const MIN_POSITIONS: usize = 64;

/// Whether `g` takes this path: several images, each with enough output positions.
pub(super) fn suits(g: &Geom) -> bool {
    g.b > 1 && g.hw_out() >= MIN_POSITIONS
}

/// Images per thread (the last thread may get fewer).
fn images_per_thread(g: &Geom) -> usize {
    g.b.div_ceil(threads().min(g.b).max(1))
}

/// Every im2col row's plan, computed once per call rather than once per image.
fn plans(g: &Geom) -> Vec<RowPlan> {
    (0..g.ckk()).map(|r| RowPlan::new(g, r)).collect()
}

/// One image's im2col `[C*KH*KW, HW]` into `cols`, returned as written.
fn im2col_image<'a>(x: &[f32], g: &Geom, plans: &[RowPlan], cols: &'a mut [MaybeUninit<f32>]) -> &'a mut [f32] {
    let (hw, plane) = (g.hw_out(), g.h * g.w);
    for (r, (row, rp)) in cols.chunks_exact_mut(hw).zip(plans).enumerate() {
        let c = r / (g.kh * g.kw);
        rp.unfold(g, &x[c * plane..][..plane], row);
    }
    // SAFETY: `unfold` wrote every value of every row.
    unsafe { assume_init(cols) }
}

/// `y [B, C_out, HW] = w [C_out, C*KH*KW] @ im2col(x_b) (+ bias)` for every image `b`. With `keep_cols` the
/// images' im2col matrices are returned too, `[B, C*KH*KW, HW]`, for the backward (else it recomputes them).
pub(super) fn forward(
    x: &[f32],
    w: &[f32],
    bias: Option<&[f32]>,
    g: &Geom,
    keep_cols: bool,
) -> (Vec<f32>, Option<Vec<f32>>) {
    let (ckk, hw) = (g.ckk(), g.hw_out());
    let (img_in, img_out, img_cols) = (g.c * g.h * g.w, g.c_out * hw, ckk * hw);
    let per = images_per_thread(g);
    let plans = plans(g);
    // One thread's images from `first`: their outputs `ys` and, when kept, their im2col matrices `kept`.
    let work = |first: usize, ys: &mut [MaybeUninit<f32>], mut kept: Option<&mut [MaybeUninit<f32>]>| {
        let mut local = if kept.is_none() { vec![0f32; img_cols] } else { Vec::new() };
        for (i, yb) in ys.chunks_exact_mut(img_out).enumerate() {
            let target = match kept.as_deref_mut() {
                Some(k) => &mut k[i * img_cols..][..img_cols],
                None => as_uninit(&mut local),
            };
            let cols = im2col_image(&x[(first + i) * img_in..][..img_in], g, &plans, target);
            // SAFETY: yb holds C_out x HW values, row stride HW; the gemm writes all of them.
            unsafe {
                let (lhs, rhs) = (Operand::row_major(w, ckk), Operand::row_major(cols, hw));
                gemm_into(yb.as_mut_ptr() as *mut f32, hw, g.c_out, hw, ckk, lhs, rhs, false, false);
            }
            if let Some(bias) = bias {
                // SAFETY: written by the gemm just above.
                let yb = unsafe { assume_init(yb) };
                yb.chunks_exact_mut(hw).zip(bias).for_each(|(row, b)| row.iter_mut().for_each(|v| *v += b));
            }
        }
    };
    let mut kept_all = None;
    let y = filled_by(g.b * img_out, |y| {
        if keep_cols {
            kept_all = Some(filled_by(g.b * img_cols, |kept| {
                let mut parts: Vec<_> = y.chunks_mut(per * img_out).zip(kept.chunks_mut(per * img_cols)).collect();
                par_parts(&mut parts, 1, |t, p| {
                    let (ys, ks) = &mut p[0];
                    work(t * per, ys, Some(ks))
                });
            }));
        } else {
            par_chunks(y, img_out, |part, off| work(off / img_out, part, None));
        }
    });
    (y, kept_all)
}

/// `(dx, dw, db)` of `y = conv(x, w) + bias` for the output gradient `gy [B, C_out, HW]`; `dx` only when asked.
pub(super) fn backward(
    x: &[f32],
    w: &[f32],
    gy: &[f32],
    g: &Geom,
    want_dx: bool,
    kept_cols: Option<&[f32]>,
) -> (Option<Vec<f32>>, Vec<f32>, Vec<f32>) {
    let (ckk, hw, plane) = (g.ckk(), g.hw_out(), g.h * g.w);
    let (img_in, img_out) = (g.c * plane, g.c_out * hw);
    let per = images_per_thread(g);
    let plans = plans(g);
    // One thread's images from `first`: fills their dx (when given) and returns their dw and db sums.
    let work = |first: usize, count: usize, mut dx: Option<&mut [MaybeUninit<f32>]>| {
        let mut cols = if kept_cols.is_none() { vec![0f32; ckk * hw] } else { Vec::new() };
        let mut dcols = if dx.is_some() { vec![0f32; ckk * hw] } else { Vec::new() };
        let (mut dw, mut db) = (vec![0f32; g.c_out * ckk], vec![0f32; g.c_out]);
        for i in 0..count {
            let b = first + i;
            let cols: &[f32] = match kept_cols {
                Some(k) => &k[b * ckk * hw..][..ckk * hw],
                None => im2col_image(&x[b * img_in..][..img_in], g, &plans, as_uninit(&mut cols)),
            };
            let gy_b = &gy[b * img_out..][..img_out];
            // SAFETY: dw is C_out x CKK (row stride CKK), dcols CKK x HW (row stride HW).
            unsafe {
                let (lhs, rhs) = (Operand::row_major(gy_b, hw), Operand::transposed(cols, hw));
                gemm_into(dw.as_mut_ptr(), ckk, g.c_out, ckk, hw, lhs, rhs, true, false);
            }
            db.iter_mut().zip(gy_b.chunks_exact(hw)).for_each(|(d, row)| *d += row.iter().sum::<f32>());
            if let Some(dx) = dx.as_deref_mut() {
                unsafe {
                    let (lhs, rhs) = (Operand::transposed(w, ckk), Operand::row_major(gy_b, hw));
                    gemm_into(dcols.as_mut_ptr(), hw, ckk, hw, g.c_out, lhs, rhs, false, false);
                }
                let dx_b = &mut dx[i * img_in..][..img_in];
                dx_b.fill(MaybeUninit::new(0f32));
                // SAFETY: just zeroed.
                let dx_b = unsafe { assume_init(dx_b) };
                for (r, (row, rp)) in dcols.chunks_exact(hw).zip(&plans).enumerate() {
                    let c = r / (g.kh * g.kw);
                    rp.fold(g, row, &mut dx_b[c * plane..][..plane]);
                }
            }
        }
        (dw, db)
    };
    let mut sums = Vec::new();
    let dx = if want_dx {
        Some(filled_by(g.b * img_in, |dx| {
            sums = par_parts(dx, per * img_in, |t, part| work(t * per, part.len() / img_in, Some(part)));
        }))
    } else {
        sums = par_ranges(g.b, per, |lo, hi| work(lo, hi - lo, None));
        None
    };
    let (mut dw, mut db) = sums.pop().expect("at least one image");
    for (dw_t, db_t) in sums {
        dw.iter_mut().zip(dw_t).for_each(|(a, b)| *a += b);
        db.iter_mut().zip(db_t).for_each(|(a, b)| *a += b);
    }
    (dx, dw, db)
}
