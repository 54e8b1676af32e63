//! Shared CPU helpers: f32 slices out of candle storage and work split over threads.

use candle_core::{self as candle, CpuStorage, Layout, Storage, Tensor};

/// Below this many output values a single thread is faster than spawning.
pub const PAR_MIN: usize = 1 << 15;

pub fn threads() -> usize {
    std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1)
}

/// Run `f(part, offset)` over `out` split into one contiguous part per thread (a single call when small).
pub fn par_map(out: &mut [f32], f: impl Fn(&mut [f32], usize) + Sync) {
    par_chunks(out, 1, f)
}

/// Like [`par_map`], but parts are whole multiples of `unit` values (rows, groups) so `f` never sees half a row.
pub fn par_chunks(out: &mut [f32], unit: usize, f: impl Fn(&mut [f32], usize) + Sync) {
    let threads = threads();
    let unit = unit.max(1);
    if out.len() < PAR_MIN || threads < 2 || out.len() <= unit {
        f(out, 0);
        return;
    }
    let units = out.len() / unit;
    let chunk = units.div_ceil(threads) * unit;
    std::thread::scope(|s| {
        for (i, part) in out.chunks_mut(chunk).enumerate() {
            let f = &f;
            s.spawn(move || f(part, i * chunk));
        }
    });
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
