//! Convolutions as im2col + one 2-D matmul, forward and backward.
//!
//! Why not candle's own conv1d: in candle 0.11 its kernel gradient is wrong for batches larger than one (the
//! backward runs conv1d on transposed, non-contiguous views); see the test `candle_conv1d_weight_grad_is_wrong`.
//!
//! The fused path is a single graph node (`Conv`, a `CustomOp2` over `x` and `w`): candle's backward allocates
//! and adds a zero gradient for every node, so a chain of reshape/transpose/matmul nodes costs several full
//! passes over the activations. `Conv` unfolds `x` into `cols [C_in*KH*KW, B*H_out*W_out]` (channel-major like
//! `w`), multiplies `w [C_out, C_in*KH*KW] @ cols` as one 2-D gemm and swaps the result to `[B, C_out, ...]`.
//! When `x` or `w` tracks gradients the forward keeps `cols` for the backward (taken, so freed, there); else the
//! backward would recompute it. The backward uses two more 2-D gemms:
//! `dw = gy @ cols^T` and `dcols = w^T @ gy`, then folds `dcols` back onto `x` (col2im, summing overlaps).
//! conv1d is the same code with `H = KH = 1`.
//!
//! That batched layout suits many images of few positions (the U-Net's conv1d, the encoder's 7x7 and 4x4
//! stages). Batches of larger images take [`per_image`]: the same three gemms one image at a time, so `cols`
//! stays in cache and the output needs no swap.

use candle_core::{self as candle, CpuStorage, CustomOp2, CustomOp3, Device, Layout, Shape, Tensor};

use std::mem::MaybeUninit;

use crate::cpu::{contiguous_f32, filled_by, matmul, par_chunks, par_ranges, with_f32, Operand, SendPtr};
use crate::use_fused;
use std::sync::Mutex;

/// 1-D convolution without bias: `x [B, C_in, T]`, `w [C_out, C_in, K]` -> `[B, C_out, T_out]`.
pub fn conv1d(x: &Tensor, w: &Tensor, padding: usize, stride: usize) -> candle::Result<Tensor> {
    conv1d_with_bias(x, w, None, padding, stride)
}

/// [`conv1d`] plus a per-channel `bias [C_out]`. The fused path adds the bias inside the conv node and sums its
/// gradient there: as a separate broadcast add, candle's backward reduces the gradient over the batch and time
/// axes with a slow strided sum.
pub fn conv1d_with_bias(
    x: &Tensor,
    w: &Tensor,
    bias: Option<&Tensor>,
    padding: usize,
    stride: usize,
) -> candle::Result<Tensor> {
    crate::profile::record("conv1d", &[x.dims(), w.dims()], &[padding, stride]);
    if use_fused(x) {
        conv1d_fused_with_bias(x, w, bias, padding, stride)
    } else {
        let y = conv1d_reference(x, w, padding, stride)?;
        add_channel_bias(y, bias)
    }
}

/// `y [B, C, ...] + bias [C]` as a broadcast add (the composed path).
fn add_channel_bias(y: Tensor, bias: Option<&Tensor>) -> candle::Result<Tensor> {
    match bias {
        Some(b) => {
            let mut shape = vec![1usize; y.rank()];
            shape[1] = b.elem_count();
            y.broadcast_add(&b.reshape(shape)?)
        }
        None => Ok(y),
    }
}

/// The fused path whatever the mode (tests compare it with the references directly).
#[cfg(test)]
fn conv1d_fused(x: &Tensor, w: &Tensor, padding: usize, stride: usize) -> candle::Result<Tensor> {
    conv1d_fused_with_bias(x, w, None, padding, stride)
}

fn conv1d_fused_with_bias(
    x: &Tensor,
    w: &Tensor,
    bias: Option<&Tensor>,
    padding: usize,
    stride: usize,
) -> candle::Result<Tensor> {
    let (b, c, t) = x.dims3()?;
    let (c_out, c_in, k) = w.dims3()?;
    let g = Geom::new("conv1d", [b, c, 1, t], [c_out, c_in, 1, k], [0, padding], [1, stride])?;
    apply_conv(x, w, bias, g)
}

/// Correct composed reference: im2col from shifted views (pad, narrow, stack), then one batched matmul.
/// Every op on the way has a correct candle backward.
pub fn conv1d_reference(x: &Tensor, w: &Tensor, padding: usize, stride: usize) -> candle::Result<Tensor> {
    let (b, c, _t) = x.dims3()?;
    let (c_out, c_in, k) = w.dims3()?;
    if c_in != c {
        candle::bail!("conv1d: input has {c} channels, kernel expects {c_in}");
    }
    let xp = if padding > 0 { x.pad_with_zeros(2, padding, padding)? } else { x.clone() };
    let tp = xp.dim(2)?;
    if tp < k || stride == 0 {
        candle::bail!("conv1d: padded length {tp} is shorter than kernel {k} (or stride is 0)");
    }
    let t_out = (tp - k) / stride + 1;
    let cols = (0..k)
        .map(|j| {
            let v = xp.narrow(2, j, (t_out - 1) * stride + 1)?;
            if stride == 1 {
                return Ok(v);
            }
            // Keep every `stride`-th value: pad to a multiple, fold the stride into its own axis, take index 0.
            let v = v.pad_with_zeros(2, 0, stride - 1)?;
            v.reshape((b, c, t_out, stride))?.narrow(3, 0, 1)?.squeeze(3)
        })
        .collect::<candle::Result<Vec<_>>>()?;
    let cols = Tensor::stack(&cols, 2)?.reshape((b, c * k, t_out))?; // [B, C*K, T_out], channel-major like `w`
    w.reshape((c_out, c * k))?.broadcast_matmul(&cols)
}

/// 2-D convolution without bias: `x [B, C_in, H, W]`, `w [C_out, C_in, KH, KW]` -> `[B, C_out, H_out, W_out]`.
pub fn conv2d(x: &Tensor, w: &Tensor, padding: usize, stride: usize) -> candle::Result<Tensor> {
    conv2d_with_bias(x, w, None, padding, stride)
}

/// [`conv2d`] plus a per-channel `bias [C_out]`, fused like [`conv1d_with_bias`].
pub fn conv2d_with_bias(
    x: &Tensor,
    w: &Tensor,
    bias: Option<&Tensor>,
    padding: usize,
    stride: usize,
) -> candle::Result<Tensor> {
    crate::profile::record("conv2d", &[x.dims(), w.dims()], &[padding, stride]);
    // Inference through a 1x1 kernel: candle's forward is measurably faster there (one copy fewer), and
    // without gradients its backward bugs do not matter.
    let one_by_one = w.dims().get(2..) == Some(&[1, 1][..]);
    if use_fused(x) && !(one_by_one && !x.track_op() && !w.track_op()) {
        conv2d_fused_with_bias(x, w, bias, padding, stride)
    } else {
        add_channel_bias(conv2d_reference(x, w, padding, stride)?, bias)
    }
}

/// The fused path whatever the mode.
#[cfg(test)]
fn conv2d_fused(x: &Tensor, w: &Tensor, padding: usize, stride: usize) -> candle::Result<Tensor> {
    conv2d_fused_with_bias(x, w, None, padding, stride)
}

fn conv2d_fused_with_bias(
    x: &Tensor,
    w: &Tensor,
    bias: Option<&Tensor>,
    padding: usize,
    stride: usize,
) -> candle::Result<Tensor> {
    let (b, c, h, wd) = x.dims4()?;
    let (c_out, c_in, kh, kw) = w.dims4()?;
    let g = Geom::new("conv2d", [b, c, h, wd], [c_out, c_in, kh, kw], [padding; 2], [stride; 2])?;
    apply_conv(x, w, bias, g)
}

fn apply_conv(x: &Tensor, w: &Tensor, bias: Option<&Tensor>, g: Geom) -> candle::Result<Tensor> {
    apply_conv_in(x, w, bias, g, per_image::suits(&g))
}

/// [`apply_conv`] with the layout chosen by the caller (tests run both).
fn apply_conv_in(x: &Tensor, w: &Tensor, bias: Option<&Tensor>, g: Geom, per_image: bool) -> candle::Result<Tensor> {
    let keep_cols = x.track_op() || w.track_op();
    let op = Conv { g, keep_cols, per_image, cols: Mutex::new(None) };
    let (x, w) = (x.contiguous()?, w.contiguous()?);
    match bias {
        None => x.apply_op2(&w, op),
        Some(b) => {
            if b.dims() != [g.c_out] {
                candle::bail!("conv bias is {:?}, expected [{}]", b.dims(), g.c_out);
            }
            x.apply_op3(&w, &b.contiguous()?, op)
        }
    }
}

/// candle's conv2d.
pub fn conv2d_reference(x: &Tensor, w: &Tensor, padding: usize, stride: usize) -> candle::Result<Tensor> {
    x.conv2d(w, padding, stride, 1, 1)
}

/// Sizes of one convolution, seen as 2-D (conv1d has `h = kh = 1`, no padding or stride on that axis).
#[derive(Debug, Clone, Copy)]
struct Geom {
    b: usize,
    c: usize,
    h: usize,
    w: usize,
    c_out: usize,
    kh: usize,
    kw: usize,
    ph: usize,
    pw: usize,
    sh: usize,
    sw: usize,
    ho: usize,
    wo: usize,
    /// conv1d inputs and outputs are 3-D.
    one_d: bool,
}

impl Geom {
    fn new(
        op: &str,
        [b, c, h, w]: [usize; 4],
        [c_out, c_in, kh, kw]: [usize; 4],
        [ph, pw]: [usize; 2],
        [sh, sw]: [usize; 2],
    ) -> candle::Result<Self> {
        if c_in != c {
            candle::bail!("{op}: input has {c} channels, kernel expects {c_in}");
        }
        if sh == 0 || sw == 0 || h + 2 * ph < kh || w + 2 * pw < kw {
            candle::bail!(
                "{op}: padded input {}x{} is smaller than kernel {kh}x{kw} (or stride is 0)",
                h + 2 * ph,
                w + 2 * pw
            );
        }
        let (ho, wo) = ((h + 2 * ph - kh) / sh + 1, (w + 2 * pw - kw) / sw + 1);
        Ok(Self { b, c, h, w, c_out, kh, kw, ph, pw, sh, sw, ho, wo, one_d: op == "conv1d" })
    }

    /// Rows of `cols` (and columns of the flattened kernel).
    fn ckk(&self) -> usize {
        self.c * self.kh * self.kw
    }

    /// Output positions per image.
    fn hw_out(&self) -> usize {
        self.ho * self.wo
    }

    /// Columns of `cols`: every output position of every image.
    fn n(&self) -> usize {
        self.b * self.hw_out()
    }

    fn out_shape(&self) -> Shape {
        if self.one_d {
            Shape::from((self.b, self.c_out, self.wo))
        } else {
            Shape::from((self.b, self.c_out, self.ho, self.wo))
        }
    }

    fn in_shape(&self) -> Shape {
        if self.one_d {
            Shape::from((self.b, self.c, self.w))
        } else {
            Shape::from((self.b, self.c, self.h, self.w))
        }
    }

    /// Output positions `lo..hi` along one axis whose input index `o * s + j - p` lies inside `0..len`.
    fn valid(out: usize, len: usize, j: usize, p: usize, s: usize) -> (usize, usize) {
        let lo = if j >= p { 0 } else { (p - j).div_ceil(s) };
        let hi = if len + p <= j { 0 } else { ((len + p - j - 1) / s + 1).min(out) };
        (lo.min(hi), hi)
    }
}

/// Unfold `x [B, C, H, W]` into `cols [C*KH*KW, B*H_out*W_out]`; padded positions are zero.
fn im2col(x: &[f32], g: &Geom) -> Vec<f32> {
    let (n, hw, plane) = (g.n(), g.hw_out(), g.h * g.w);
    filled_by(g.ckk() * n, |cols| {
        par_rows(cols, n, |part, off| {
            for (ri, row) in part.chunks_exact_mut(n).enumerate() {
                let r = off / n + ri;
                let (c, rp) = (r / (g.kh * g.kw), RowPlan::new(g, r));
                for b in 0..g.b {
                    rp.unfold(g, &x[(b * g.c + c) * plane..][..plane], &mut row[b * hw..][..hw]);
                }
            }
        })
    })
}

/// Row `r = (c, i, j)` of an image's im2col, `dst[oh * W_out + ow] = plane[oh*sh + i - ph][ow*sw + j - pw]`
/// (zero outside the plane, `plane` the image's channel `c`), and its fold back (col2im adds `dst` onto
/// `plane`): which output positions read inside the plane, computed once per row and applied to every image
/// (the divisions here cost more than a short row's copy).
///
/// The loops use raw pointers: the rows are short (4-28 values in the policy's networks) and im2col runs over
/// tens of millions of values per training step, so per-slice bounds checks and iterator setup were most of
/// its cost.
#[derive(Clone, Copy)]
struct RowPlan {
    i: usize,
    j: usize,
    w_lo: usize,
    w_hi: usize,
    h_lo: usize,
    h_hi: usize,
}

impl RowPlan {
    fn new(g: &Geom, r: usize) -> Self {
        let (i, j) = ((r / g.kw) % g.kh, r % g.kw);
        let (w_lo, w_hi) = Geom::valid(g.wo, g.w, j, g.pw, g.sw);
        let (h_lo, h_hi) = Geom::valid(g.ho, g.h, i, g.ph, g.sh);
        Self { i, j, w_lo, w_hi, h_lo, h_hi }
    }

    /// The plane offset of output row `oh`'s first valid position (only when `w_lo < w_hi`).
    #[inline(always)]
    fn start(&self, g: &Geom, oh: usize) -> usize {
        (oh * g.sh + self.i - g.ph) * g.w + self.w_lo * g.sw + self.j - g.pw
    }

    #[inline(always)]
    fn unfold(&self, g: &Geom, plane: &[f32], dst: &mut [MaybeUninit<f32>]) {
        let Self { w_lo, w_hi, h_lo, h_hi, .. } = *self;
        assert!(plane.len() == g.h * g.w && dst.len() == g.ho * g.wo, "unfold: plane or row size");
        let (wo, n) = (g.wo, w_hi - w_lo);
        let d0 = dst.as_mut_ptr() as *mut f32;
        // SAFETY: `valid` keeps oh in h_lo..h_hi <= H_out and ow in w_lo..w_hi <= W_out with input row
        // oh*sh + i - ph < H and column ow*sw + j - pw < W, so every read is inside `plane` and every write
        // inside `dst` (sizes asserted above); all H_out*W_out values of `dst` are written.
        unsafe {
            zero(d0, h_lo * wo);
            zero(d0.add(h_hi * wo), (g.ho - h_hi) * wo);
            for oh in h_lo..h_hi {
                let d = d0.add(oh * wo);
                if n == 0 {
                    zero(d, wo);
                    continue;
                }
                let src = plane.as_ptr().add(self.start(g, oh));
                zero(d, w_lo);
                match g.sw {
                    1 => std::ptr::copy_nonoverlapping(src, d.add(w_lo), n),
                    // A constant stride lets the compiler vectorise the gather (the encoder's downsampling).
                    2 => gather::<2>(src, d.add(w_lo), n),
                    s => (0..n).for_each(|k| *d.add(w_lo + k) = *src.add(k * s)),
                }
                zero(d.add(w_hi), wo - w_hi);
            }
        }
    }

    #[inline(always)]
    fn fold(&self, g: &Geom, src: &[f32], plane: &mut [f32]) {
        let Self { w_lo, w_hi, h_lo, h_hi, .. } = *self;
        assert!(plane.len() == g.h * g.w && src.len() == g.ho * g.wo, "fold: plane or row size");
        let n = w_hi - w_lo;
        if n == 0 {
            return; // the kernel column never lands inside the plane (and its start offset would underflow)
        }
        // SAFETY: the index ranges of `unfold`, with the roles of source and destination swapped.
        unsafe {
            for oh in h_lo..h_hi {
                let s = src.as_ptr().add(oh * g.wo + w_lo);
                let d = plane.as_mut_ptr().add(self.start(g, oh));
                if g.sw == 1 {
                    for k in 0..n {
                        *d.add(k) += *s.add(k);
                    }
                } else {
                    for k in 0..n {
                        *d.add(k * g.sw) += *s.add(k);
                    }
                }
            }
        }
    }
}

/// `d[k] = src[k * S]` for `k < n`.
///
/// # Safety
/// `src` valid for `(n - 1) * S + 1` reads and `d` for `n` writes.
#[inline(always)]
unsafe fn gather<const S: usize>(src: *const f32, d: *mut f32, n: usize) {
    for k in 0..n {
        // SAFETY: k < n (the caller's contract).
        unsafe { *d.add(k) = *src.add(k * S) };
    }
}

/// Zeroes `n` values at `d`: inline for the few-value padding borders (a memset call each cost more than the
/// copy between them), memset beyond.
///
/// # Safety
/// `d` must be valid for `n` writes.
#[inline(always)]
unsafe fn zero(d: *mut f32, n: usize) {
    if n <= 8 {
        for k in 0..n {
            // SAFETY: k < n (the caller's contract).
            unsafe { *d.add(k) = 0.0 };
        }
    } else {
        // SAFETY: the caller's contract.
        unsafe { std::ptr::write_bytes(d, 0, n) };
    }
}

/// Fold `cols [C*KH*KW, B*H_out*W_out]` back onto `[B, C, H, W]`, summing where windows overlap.
///
/// Threads split the channels; each walks its rows of `cols` in order (one row feeds the same kernel offset
/// of every image), so the large matrix is read sequentially and the small planes stay in cache.
fn col2im(cols: &[f32], g: &Geom) -> Vec<f32> {
    let (n, hw, plane) = (g.n(), g.hw_out(), g.h * g.w);
    let kk = g.kh * g.kw;
    let mut x = vec![0f32; g.b * g.c * plane];
    let x_ptr = SendPtr(x.as_mut_ptr());
    let channels = |c0: usize, c1: usize| {
        let x = x_ptr;
        for c in c0..c1 {
            for r in c * kk..(c + 1) * kk {
                let (row, rp) = (&cols[r * n..][..n], RowPlan::new(g, r));
                for b in 0..g.b {
                    // SAFETY: plane (b, c) lies inside x; threads own disjoint channel ranges, so no two write
                    // the same plane.
                    let xs = unsafe { std::slice::from_raw_parts_mut(x.get().add((b * g.c + c) * plane), plane) };
                    rp.fold(g, &row[b * hw..][..hw], xs);
                }
            }
        }
    };
    let parts = if x.len() < PAR_COPY_MIN { 1 } else { crate::cpu::threads().min(g.c) };
    par_ranges(g.c, g.c.div_ceil(parts.max(1)), channels);
    x
}

/// `[d0, d1, inner]` -> `[d1, d0, inner]` (between the gemm layout `[C_out, B, HW]` and `[B, C_out, HW]`),
/// adding `bias[i]` to every value of source row group `i` when given (the conv bias, `i` = output channel).
fn swap01(src: &[f32], d0: usize, d1: usize, inner: usize, bias: Option<&[f32]>) -> Vec<f32> {
    filled_by(src.len(), |out| {
        par_rows(out, inner, |part, off| {
            for (ri, row) in part.chunks_exact_mut(inner).enumerate() {
                let r = off / inner + ri;
                let (j, i) = (r / d0, r % d0);
                let s = &src[(i * d1 + j) * inner..][..inner];
                let b = bias.map_or(0.0, |b| b[i]);
                row.iter_mut().zip(s).for_each(|(d, v)| {
                    d.write(v + b);
                });
            }
        })
    })
}

/// Per-row sums of `[rows, n]` (the bias gradient from `gy [C_out, B*HW]`).
fn row_sums(m: &[f32], n: usize) -> Vec<f32> {
    m.chunks_exact(n).map(|r| r.iter().sum()).collect()
}

/// Memory-bound loops (copies, gathers) below this many output values stay on one thread: spawning costs more.
const PAR_COPY_MIN: usize = 1 << 18;

/// [`par_chunks`] for memory-bound loops.
fn par_rows<T: Send>(out: &mut [T], unit: usize, f: impl Fn(&mut [T], usize) + Sync) {
    if out.len() < PAR_COPY_MIN {
        f(out, 0)
    } else {
        par_chunks(out, unit, f)
    }
}

/// One convolution as a single graph node over `(x, w)`.
struct Conv {
    g: Geom,
    /// Keep the forward's `cols` for the backward (only when something tracks gradients).
    keep_cols: bool,
    /// One image at a time ([`per_image`]) instead of the whole batch as one matrix.
    per_image: bool,
    cols: Mutex<Option<Vec<f32>>>,
}

impl Conv {
    /// `y = w @ im2col(x) (+ bias)`, swapped to `[B, C_out, ...]`.
    fn forward(&self, x: &[f32], w: &[f32], bias: Option<&[f32]>) -> candle::Result<(CpuStorage, Shape)> {
        let g = &self.g;
        if x.len() != g.b * g.c * g.h * g.w || w.len() != g.c_out * g.ckk() {
            candle::bail!("conv: storage sizes do not match {g:?}");
        }
        if self.per_image {
            let (y, cols) = per_image::forward(x, w, bias, g, self.keep_cols);
            if cols.is_some() {
                *self.cols.lock().unwrap_or_else(|e| e.into_inner()) = cols;
            }
            return Ok((CpuStorage::F32(y), g.out_shape()));
        }
        let cols = im2col(x, g);
        let (ckk, n) = (g.ckk(), g.n());
        let y2 = matmul(g.c_out, n, ckk, Operand::row_major(w, ckk), Operand::row_major(&cols, n)); // [C_out, B*HW]
        if self.keep_cols {
            *self.cols.lock().unwrap_or_else(|e| e.into_inner()) = Some(cols);
        }
        // With one image `[C_out, HW]` is already the output layout; swap01 over d1 = 1 is then a copy
        // (plus the bias).
        let y = swap01(&y2, g.c_out, g.b, g.hw_out(), bias);
        Ok((CpuStorage::F32(y), g.out_shape()))
    }

    /// `(dx, dw, db)`: `db` is the bias gradient (the output gradient summed per channel); `dx` is `None` when
    /// `x` tracks no gradient (a first layer's input: candle would drop it, and it is the larger half of the
    /// backward there).
    fn backward(&self, x: &Tensor, w: &Tensor, gy: &Tensor) -> candle::Result<(Option<Tensor>, Tensor, Tensor)> {
        let g = &self.g;
        let dev = &Device::Cpu;
        let gy = gy.detach().contiguous()?;
        let w = w.detach().contiguous()?;
        let (dx, dw, db) = if self.per_image {
            let want_dx = x.track_op();
            let x = x.detach().contiguous()?;
            let kept = self.cols.lock().unwrap_or_else(|e| e.into_inner()).take();
            with_f32(&x, "conv-bwd", |xs| {
                with_f32(&w, "conv-bwd", |ws| {
                    with_f32(&gy, "conv-bwd", |gys| per_image::backward(xs, ws, gys, g, want_dx, kept.as_deref()))
                })
            })???
        } else {
            self.backward_batched(x, &w, &gy)?
        };
        let dx = dx.map(|dx| Tensor::from_vec(dx, g.in_shape(), dev)).transpose()?;
        Ok((dx, Tensor::from_vec(dw, w.shape(), dev)?, Tensor::from_vec(db, g.c_out, dev)?))
    }

    /// The batched layout's backward: two gemms over the whole batch's `cols`.
    #[allow(clippy::type_complexity)]
    fn backward_batched(
        &self,
        x: &Tensor,
        w: &Tensor,
        gy: &Tensor,
    ) -> candle::Result<(Option<Vec<f32>>, Vec<f32>, Vec<f32>)> {
        let g = &self.g;
        let kept = self.cols.lock().unwrap_or_else(|e| e.into_inner()).take();
        let cols = match kept {
            Some(cols) => cols,
            None => with_f32(&x.detach().contiguous()?, "conv-bwd", |x| im2col(x, g))?,
        };
        let (ckk, n) = (g.ckk(), g.n());
        with_f32(gy, "conv-bwd", |gy| {
            // [C_out, B*HW]: with one image already that layout.
            let swapped = (g.b > 1).then(|| swap01(gy, g.b, g.c_out, g.hw_out(), None));
            let gy2 = swapped.as_deref().unwrap_or(gy);
            let dw = matmul(g.c_out, ckk, n, Operand::row_major(gy2, n), Operand::transposed(&cols, n));
            drop(cols);
            let db = row_sums(gy2, n);
            let dx = x.track_op().then(|| {
                with_f32(w, "conv-bwd", |w| {
                    // [CKK, B*HW], folded back onto x.
                    let dcols = matmul(ckk, n, g.c_out, Operand::transposed(w, ckk), Operand::row_major(gy2, n));
                    col2im(&dcols, g)
                })
            });
            Ok((dx.transpose()?, dw, db))
        })?
    }
}

impl CustomOp2 for Conv {
    fn name(&self) -> &'static str {
        "falcon-conv"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> candle::Result<(CpuStorage, Shape)> {
        self.forward(contiguous_f32(s1, l1, "conv")?, contiguous_f32(s2, l2, "conv")?, None)
    }

    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        _y: &Tensor,
        gy: &Tensor,
    ) -> candle::Result<(Option<Tensor>, Option<Tensor>)> {
        let (dx, dw, _) = self.backward(x, w, gy)?;
        Ok((dx, Some(dw)))
    }
}

/// The same node with a bias as third input.
impl CustomOp3 for Conv {
    fn name(&self) -> &'static str {
        "falcon-conv-bias"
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
        let bias = contiguous_f32(s3, l3, "conv")?;
        self.forward(contiguous_f32(s1, l1, "conv")?, contiguous_f32(s2, l2, "conv")?, Some(bias))
    }

    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        b: &Tensor,
        _y: &Tensor,
        gy: &Tensor,
    ) -> candle::Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let (dx, dw, db) = self.backward(x, w, gy)?;
        Ok((dx, Some(dw), Some(db.reshape(b.shape())?)))
    }
}

mod per_image;
#[cfg(test)]
mod tests;
