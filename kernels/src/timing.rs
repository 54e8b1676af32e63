//! How every benchmark of the workspace times its work: one untimed warm-up call (first-touch allocations,
//! thread-pool start), then medians of timed calls, with the alternatives of a comparison interleaved call by
//! call so that load from other processes (this machine is shared) hits all of them alike.

use std::time::Instant;

use crate::Mode;

/// The median of `samples`: the upper of the two middle values for an even count, NaN for none.
pub fn median(samples: &[f64]) -> f64 {
    if samples.is_empty() {
        return f64::NAN;
    }
    let mut sorted = samples.to_vec();
    sorted.sort_by(f64::total_cmp);
    sorted[sorted.len() / 2]
}

/// Milliseconds that `f` took, and its result.
pub fn time_ms<T>(f: impl FnOnce() -> T) -> (f64, T) {
    let start = Instant::now();
    let out = f();
    (start.elapsed().as_secs_f64() * 1e3, out)
}

/// The milliseconds of every timed call of `n` alternatives (`run(i)` runs alternative `i`): one untimed
/// warm-up call of each, then `runs` (at least one) rounds that call each alternative once, in order.
pub fn samples_ms<E>(n: usize, runs: usize, mut run: impl FnMut(usize) -> Result<(), E>) -> Result<Vec<Vec<f64>>, E> {
    let mut samples = vec![Vec::with_capacity(runs.max(1)); n];
    for round in 0..=runs.max(1) {
        for (i, times) in samples.iter_mut().enumerate() {
            let (ms, result) = time_ms(|| run(i));
            result?;
            if round > 0 {
                times.push(ms);
            }
        }
    }
    Ok(samples)
}

/// Median milliseconds of each of `fs` over `runs` calls, interleaved as [`samples_ms`] does.
pub fn median_ms_interleaved<E, const N: usize>(
    runs: usize,
    mut fs: [&mut dyn FnMut() -> Result<(), E>; N],
) -> Result<[f64; N], E> {
    let samples = samples_ms(N, runs, |i| fs[i]())?;
    Ok(std::array::from_fn(|i| median(&samples[i])))
}

/// Median milliseconds of `f` over `runs` calls after a warm-up.
pub fn median_ms<E>(runs: usize, mut f: impl FnMut() -> Result<(), E>) -> Result<f64, E> {
    Ok(median_ms_interleaved(runs, [&mut f])?[0])
}

/// `(composed, fused)`: median milliseconds of `f` with the kernels in each [`Mode`] on this thread, the two
/// alternating call by call.
pub fn median_ms_composed_fused<E>(runs: usize, mut f: impl FnMut() -> Result<(), E>) -> Result<(f64, f64), E> {
    let samples = samples_ms(Mode::BOTH.len(), runs, |i| crate::with_mode(Mode::BOTH[i], &mut f))?;
    Ok((median(&samples[0]), median(&samples[1])))
}

/// The machine the figures come from: CPU model (`/proc/cpuinfo`) and the threads the kernels use.
pub fn machine() -> String {
    let model = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split(':').nth(1))
                .map(|m| m.trim().to_string())
        })
        .unwrap_or_else(|| "unknown CPU".to_string());
    format!("{model}, {} threads", crate::threads())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn median_takes_the_middle_value() {
        assert_eq!(median(&[3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(&[4.0, 1.0, 3.0, 2.0]), 3.0, "upper middle for an even count");
        assert_eq!(median(&[5.0]), 5.0);
        assert!(median(&[]).is_nan());
    }

    #[test]
    fn alternatives_interleave_after_one_warm_up_each() {
        let mut order = Vec::new();
        let samples = samples_ms(2, 3, |i| {
            order.push(i);
            Ok::<(), ()>(())
        })
        .unwrap();
        assert_eq!(order, [0, 1, 0, 1, 0, 1, 0, 1], "warm-up round, then 3 timed rounds");
        assert_eq!(samples.iter().map(Vec::len).collect::<Vec<_>>(), [3, 3]);
        assert!(samples.iter().flatten().all(|&ms| ms >= 0.0));
        // At least one timed run, whatever is asked.
        assert_eq!(samples_ms(1, 0, |_| Ok::<(), ()>(())).unwrap()[0].len(), 1);
    }

    #[test]
    fn errors_stop_the_timing() {
        let mut calls = 0;
        let r = median_ms(5, || {
            calls += 1;
            if calls == 3 {
                Err("third call failed")
            } else {
                Ok(())
            }
        });
        assert_eq!((r, calls), (Err("third call failed"), 3));
    }

    #[test]
    fn each_mode_runs_its_own_calls() {
        let mut seen = Vec::new();
        median_ms_composed_fused(2, || {
            seen.push(crate::mode());
            Ok::<(), ()>(())
        })
        .unwrap();
        assert_eq!(seen, [Mode::Composed, Mode::Fused].repeat(3));
        assert_eq!(crate::mode(), Mode::Fused, "the thread's mode is back");
    }
}
