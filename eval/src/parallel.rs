//! Independent episodes on worker threads: each worker takes the next index in turn, results come back in index
//! order, so any number of workers gives the same result list.

use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;

/// Worker threads for `jobs` (default: one per core), never more than the `work` items.
pub fn workers(jobs: Option<usize>, work: usize) -> usize {
    let jobs = jobs.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    jobs.max(1).min(work.max(1))
}

/// Runs `work(i)` for every `i` in `0..n` on `jobs` threads and returns the results in index order; `done` sees
/// each result as it arrives (a progress bar). The first error stops the workers from taking new items and is
/// returned.
pub fn run_indexed<T: Send>(
    n: usize,
    jobs: usize,
    work: impl Fn(usize) -> anyhow::Result<T> + Sync,
    done: impl Fn(&T) + Sync,
) -> anyhow::Result<Vec<T>> {
    let next = AtomicUsize::new(0);
    let failed = std::sync::atomic::AtomicBool::new(false);
    let results: Mutex<Vec<Option<T>>> = Mutex::new((0..n).map(|_| None).collect());
    std::thread::scope(|scope| -> anyhow::Result<()> {
        let handles: Vec<_> = (0..jobs.max(1).min(n.max(1)))
            .map(|_| {
                scope.spawn(|| -> anyhow::Result<()> {
                    loop {
                        let i = next.fetch_add(1, Ordering::Relaxed);
                        if i >= n || failed.load(Ordering::Relaxed) {
                            return Ok(());
                        }
                        let value = work(i).inspect_err(|_| failed.store(true, Ordering::Relaxed))?;
                        done(&value);
                        results.lock().expect("results lock")[i] = Some(value);
                    }
                })
            })
            .collect();
        for h in handles {
            h.join().map_err(|_| anyhow::anyhow!("a worker thread panicked"))??;
        }
        Ok(())
    })?;
    Ok(results.into_inner().expect("results lock").into_iter().flatten().collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn results_come_back_in_index_order_whatever_the_worker_count() {
        for jobs in [1, 2, 5] {
            let seen = AtomicUsize::new(0);
            let out = run_indexed(
                7,
                jobs,
                |i| Ok(i * 10),
                |_| {
                    seen.fetch_add(1, Ordering::Relaxed);
                },
            )
            .unwrap();
            assert_eq!(out, vec![0, 10, 20, 30, 40, 50, 60]);
            assert_eq!(seen.load(Ordering::Relaxed), 7);
        }
    }

    #[test]
    fn an_error_is_returned_and_named() {
        let err =
            run_indexed(4, 2, |i| if i == 2 { anyhow::bail!("item {i} broke") } else { Ok(i) }, |_| {}).unwrap_err();
        assert_eq!(err.to_string(), "item 2 broke");
    }

    #[test]
    fn workers_default_to_the_cores_and_never_exceed_the_work() {
        assert_eq!(workers(Some(8), 3), 3);
        assert_eq!(workers(Some(0), 3), 1);
        assert!(workers(None, 1000) >= 1);
    }
}
