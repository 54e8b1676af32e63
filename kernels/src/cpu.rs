//! Shared CPU helpers: f32 slices out of candle storage and work split over threads.

use std::mem::MaybeUninit;
use std::sync::Mutex;

use candle_core::{self as candle, CpuStorage, Layout, Storage, Tensor};

/// Below this many output values a single thread is faster than spawning.
pub const PAR_MIN: usize = 1 << 15;

/// Worker threads for the kernels: the CPUs this process may run on, read once (the query reads cgroup files,
/// which showed in profiles when asked per op).
pub fn threads() -> usize {
    static THREADS: std::sync::OnceLock<usize> = std::sync::OnceLock::new();
    *THREADS.get_or_init(|| std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1))
}

/// Run `f(part, offset)` over `out` split into one contiguous part per thread (a single call when small).
pub fn par_map(out: &mut [f32], f: impl Fn(&mut [f32], usize) + Sync) {
    par_chunks(out, 1, f)
}

/// Like [`par_map`], but parts are whole multiples of `unit` values (rows, groups) so `f` never sees half a row.
pub fn par_chunks<T: Send>(out: &mut [T], unit: usize, f: impl Fn(&mut [T], usize) + Sync) {
    let threads = threads();
    let unit = unit.max(1);
    if out.len() < PAR_MIN || threads < 2 || out.len() <= unit {
        f(out, 0);
        return;
    }
    let chunk = (out.len() / unit).div_ceil(threads) * unit;
    par_parts(out, chunk, |i, part| f(part, i * chunk));
}

/// `f(i)` for `i in 0..parts`, the results in order: part 0 on the calling thread, the others on the kernels'
/// thread pool. Handing a part to a pooled thread costs about 10 us here where spawning a thread cost 40-70 us
/// (`cargo bench -p falcon-kernels --bench design -- spawn`), and a training step makes hundreds of these
/// calls. A panic in any part is re-raised on the calling thread. Parts run in the caller's [`crate::Mode`].
pub fn par_run<R: Send>(parts: usize, f: impl Fn(usize) -> R + Sync) -> Vec<R> {
    if parts <= 1 {
        return (0..parts).map(f).collect();
    }
    let slots: Vec<Mutex<Option<R>>> = (0..parts).map(|_| Mutex::new(None)).collect();
    let put = |i: usize| *slots[i].lock().unwrap_or_else(|e| e.into_inner()) = Some(f(i));
    // A pooled part decides nothing itself: any kernel it calls runs in the caller's mode.
    let mode = crate::mode();
    pool().in_place_scope(|s| {
        let put = &put;
        for i in 1..parts {
            s.spawn(move |_| crate::with_mode(mode, || put(i)));
        }
        put(0);
    });
    slots.into_iter().map(|m| m.into_inner().unwrap_or_else(|e| e.into_inner()).expect("every part ran")).collect()
}

/// The kernels' own pool: one thread fewer than the CPUs, since the calling thread runs a part itself (with
/// rayon's global pool, one thread per CPU, an idle third thread would wait beside the two working ones).
fn pool() -> &'static rayon::ThreadPool {
    static POOL: std::sync::OnceLock<rayon::ThreadPool> = std::sync::OnceLock::new();
    POOL.get_or_init(|| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads().saturating_sub(1).max(1))
            .thread_name(|i| format!("falcon-kernels-{i}"))
            .build()
            .expect("building the kernels' thread pool")
    })
}

/// `f(i, part)` over `out` in parts of `chunk` values (the last shorter), as [`par_run`]; each part's result
/// in order.
pub fn par_parts<T: Send, R: Send>(out: &mut [T], chunk: usize, f: impl Fn(usize, &mut [T]) -> R + Sync) -> Vec<R> {
    let parts: Vec<Mutex<&mut [T]>> = out.chunks_mut(chunk.max(1)).map(Mutex::new).collect();
    par_run(parts.len(), |i| f(i, &mut parts[i].lock().unwrap_or_else(|e| e.into_inner())))
}

/// `f(lo, hi)` over `0..n` in ranges of `per` (the last shorter), as [`par_run`]; the results in range order.
/// For work that writes disjoint parts of a buffer through a [`SendPtr`] or returns per-thread partial sums.
pub fn par_ranges<R: Send>(n: usize, per: usize, f: impl Fn(usize, usize) -> R + Sync) -> Vec<R> {
    let per = per.max(1);
    par_run(n.div_ceil(per).max(1), |i| f(i * per, ((i + 1) * per).min(n)))
}

/// The f32 values of a contiguous layout, or an error naming `op`.
pub fn contiguous_f32<'a>(s: &'a CpuStorage, l: &Layout, op: &str) -> candle::Result<&'a [f32]> {
    let data = match s {
        CpuStorage::F32(d) => d,
        _ => candle::bail!("{op}: only f32 is supported"),
    };
    match l.contiguous_offsets() {
        Some((a, b)) => Ok(&data[a..b]),
        None => candle::bail!("{op}: input must be contiguous"),
    }
}

/// Run `f` on the f32 values of a contiguous CPU tensor (no copy).
pub fn with_f32<R>(t: &Tensor, op: &str, f: impl FnOnce(&[f32]) -> R) -> candle::Result<R> {
    let (storage, layout) = t.storage_and_layout();
    match &*storage {
        Storage::Cpu(s) => Ok(f(contiguous_f32(s, layout, op)?)),
        _ => candle::bail!("{op}: only CPU tensors are supported"),
    }
}

/// A `len`-value buffer that `fill` initialises completely, without zero-filling it first (a memset of every
/// im2col/gemm output was 8-10% of a training step).
///
/// `fill` must write every value: the buffer is returned as initialised.
pub fn filled_by(len: usize, fill: impl FnOnce(&mut [MaybeUninit<f32>])) -> Vec<f32> {
    let mut v: Vec<f32> = Vec::with_capacity(len);
    fill(&mut v.spare_capacity_mut()[..len]);
    // SAFETY: `fill` initialised all `len` values (its contract above).
    unsafe { v.set_len(len) };
    v
}

/// Views initialised `MaybeUninit` values as plain values.
///
/// # Safety
/// Every value of `s` must be initialised.
pub unsafe fn assume_init(s: &mut [MaybeUninit<f32>]) -> &mut [f32] {
    // SAFETY: MaybeUninit<f32> has f32's layout; the caller guarantees initialisation.
    unsafe { &mut *(s as *mut [MaybeUninit<f32>] as *mut [f32]) }
}

/// A matrix operand for [`matmul`]: values with row and column strides (a transpose is a swap of strides).
#[derive(Clone, Copy)]
pub struct Operand<'a> {
    pub data: &'a [f32],
    pub row_stride: usize,
    pub col_stride: usize,
}

impl<'a> Operand<'a> {
    pub fn row_major(data: &'a [f32], cols: usize) -> Self {
        Self { data, row_stride: cols, col_stride: 1 }
    }

    /// The transpose of a row-major matrix with `cols` columns.
    pub fn transposed(data: &'a [f32], cols: usize) -> Self {
        Self { data, row_stride: 1, col_stride: cols }
    }

    fn spans(&self, rows: usize, cols: usize) -> bool {
        rows == 0 || cols == 0 || (rows - 1) * self.row_stride + (cols - 1) * self.col_stride < self.data.len()
    }
}

/// `lhs [m, k] @ rhs [k, n]` into a new row-major `[m, n]` buffer, written by the gemm without zero-filling.
pub fn matmul(m: usize, n: usize, k: usize, lhs: Operand, rhs: Operand) -> Vec<f32> {
    filled_by(m * n, |dst| {
        // SAFETY: dst holds m x n values, row stride n.
        unsafe { gemm_into(dst.as_mut_ptr() as *mut f32, n, m, n, k, lhs, rhs, false, true) }
    })
}

/// `dst [m, n] = lhs @ rhs`, or `dst += lhs @ rhs` with `accumulate`; over all threads with `threaded`.
/// Without `accumulate` every value of `dst` is written and none is read.
///
/// # Safety
/// `dst` must be valid for `m` rows of `n` values at row stride `ld`, and initialised with `accumulate`.
#[allow(clippy::too_many_arguments)]
pub unsafe fn gemm_into(
    dst: *mut f32,
    ld: usize,
    m: usize,
    n: usize,
    k: usize,
    lhs: Operand,
    rhs: Operand,
    accumulate: bool,
    threaded: bool,
) {
    assert!(lhs.spans(m, k) && rhs.spans(k, n), "matmul: operands smaller than [{m}, {k}] x [{k}, {n}]");
    if m == 0 || n == 0 {
        return;
    }
    if k == 0 {
        if !accumulate {
            for r in 0..m {
                // SAFETY: row r of dst (the caller's contract).
                unsafe { std::ptr::write_bytes(dst.add(r * ld), 0, n) };
            }
        }
        return;
    }
    let parallelism =
        if threaded && threads() > 1 { gemm::Parallelism::Rayon(threads()) } else { gemm::Parallelism::None };
    // SAFETY: dst is valid for m x n at stride ld (the caller's contract); the operands span their shapes
    // (asserted above). With read_dst false the gemm writes every value of dst without reading it.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst,
            1,
            ld as isize,
            accumulate,
            lhs.data.as_ptr(),
            lhs.col_stride as isize,
            lhs.row_stride as isize,
            rhs.data.as_ptr(),
            rhs.col_stride as isize,
            rhs.row_stride as isize,
            if accumulate { 1.0 } else { 0.0 },
            1.0,
            false,
            false,
            false,
            parallelism,
        )
    }
}

/// Views values as possibly-uninitialised ones (always sound: only valid values are written through it).
pub fn as_uninit(s: &mut [f32]) -> &mut [MaybeUninit<f32>] {
    // SAFETY: same layout; MaybeUninit<f32> accepts every f32 and callers write only f32 values.
    unsafe { &mut *(s as *mut [f32] as *mut [MaybeUninit<f32>]) }
}

/// A raw pointer handed to scoped threads that write disjoint parts of one buffer.
#[derive(Clone, Copy)]
pub struct SendPtr(pub *mut f32);
// SAFETY: only used to give scoped threads disjoint regions of a buffer that outlives them (each use says why
// the regions are disjoint).
unsafe impl Send for SendPtr {}
unsafe impl Sync for SendPtr {}

impl SendPtr {
    /// The pointer (a method, so closures capture the whole `SendPtr`, not its raw field).
    pub fn get(self) -> *mut f32 {
        self.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parts_run_once_each_in_order_and_panics_reach_the_caller() {
        assert_eq!(par_run(5, |i| i * 10), vec![0, 10, 20, 30, 40]);
        assert!(par_run(0, |i| i).is_empty());
        assert_eq!(par_ranges(10, 4, |lo, hi| (lo, hi)), vec![(0, 4), (4, 8), (8, 10)]);
        let mut v = vec![0u32; 7];
        let sums = par_parts(&mut v, 3, |i, part| {
            part.iter_mut().for_each(|x| *x = i as u32);
            part.len()
        });
        assert_eq!((v, sums), (vec![0, 0, 0, 1, 1, 1, 2], vec![3, 3, 1]));
        // Nested calls (a kernel inside a pooled part) finish too.
        assert_eq!(par_run(2, |i| par_run(2, |j| i * 2 + j)), vec![vec![0, 1], vec![2, 3]]);
        let caught = std::panic::catch_unwind(|| par_run(3, |i| if i == 2 { panic!("part 2 failed") } else { i }));
        assert!(caught.is_err());
        assert_eq!(par_run(2, |i| i), vec![0, 1], "the pool still works after a panic");
    }
}
