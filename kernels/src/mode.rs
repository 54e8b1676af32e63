//! Which implementation the public kernels take: the fused CPU kernels or the composed candle references.
//!
//! The choice belongs to the calling thread and is set for a scope ([`with_mode`], [`Mode::enter`]), not for
//! the process: a benchmark timing the composed path, or a test comparing the two, cannot switch what another
//! thread runs at the same time. The kernels' worker-pool threads never decide for themselves: a part handed to
//! the pool runs under the mode of the thread that handed it over (`cpu::par_run`).

use std::cell::Cell;
use std::marker::PhantomData;

/// The implementation the public kernels take on this thread (fused unless a scope says otherwise).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Mode {
    /// The fused kernels, for f32 tensors on the CPU (other tensors take the composed path anyway).
    #[default]
    Fused,
    /// The composed candle references, everywhere.
    Composed,
}

impl Mode {
    /// Both modes, composed first: the order benchmarks alternate in.
    pub const BOTH: [Mode; 2] = [Mode::Composed, Mode::Fused];

    /// `Fused` when `fused`, `Composed` otherwise (a command-line switch).
    pub fn from_fused(fused: bool) -> Self {
        if fused {
            Mode::Fused
        } else {
            Mode::Composed
        }
    }

    pub fn is_fused(self) -> bool {
        self == Mode::Fused
    }

    pub fn name(self) -> &'static str {
        match self {
            Mode::Fused => "fused",
            Mode::Composed => "composed",
        }
    }

    /// Take this mode on the current thread until the returned guard is dropped (then the previous one
    /// again). The guard cannot leave the thread it was made on.
    #[must_use = "the mode reverts when the guard is dropped"]
    pub fn enter(self) -> ModeGuard {
        ModeGuard { previous: MODE.with(|m| m.replace(self)), _this_thread: PhantomData }
    }
}

thread_local! {
    static MODE: Cell<Mode> = const { Cell::new(Mode::Fused) };
}

/// The mode of the current thread.
pub fn mode() -> Mode {
    MODE.with(Cell::get)
}

/// `f()` with the kernels in `mode` on this thread; the previous mode is back afterwards, also on a panic.
pub fn with_mode<R>(mode: Mode, f: impl FnOnce() -> R) -> R {
    let _guard = mode.enter();
    f()
}

/// Restores the thread's previous mode when dropped ([`Mode::enter`]).
#[derive(Debug)]
pub struct ModeGuard {
    previous: Mode,
    /// Not `Send`: the guard restores the thread-local of the thread that made it.
    _this_thread: PhantomData<*const ()>,
}

impl Drop for ModeGuard {
    fn drop(&mut self) {
        MODE.with(|m| m.set(self.previous));
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{DType, Device, Tensor};
    use std::sync::{Arc, Barrier};

    /// Two threads in different modes at the same time each see their own. With one process-wide switch the
    /// thread that set it first sees the other's setting after the first barrier, whatever the timing.
    #[test]
    fn threads_in_different_modes_each_see_their_own() {
        let barrier = Arc::new(Barrier::new(2));
        let threads: Vec<_> = Mode::BOTH
            .into_iter()
            .map(|mine| {
                let barrier = barrier.clone();
                std::thread::spawn(move || {
                    let t = Tensor::zeros(4, DType::F32, &Device::Cpu).expect("tensor");
                    with_mode(mine, || {
                        barrier.wait(); // both have set their mode
                        let seen = (mode(), crate::use_fused(&t));
                        barrier.wait(); // neither leaves its scope before both have looked
                        seen
                    })
                })
            })
            .collect();
        for (mine, thread) in Mode::BOTH.into_iter().zip(threads) {
            let (seen, fused) = thread.join().expect("thread");
            assert_eq!((seen, fused), (mine, mine.is_fused()), "the {} thread", mine.name());
        }
    }

    #[test]
    fn scopes_nest_and_restore_also_on_panic() {
        assert_eq!(mode(), Mode::Fused, "a new thread starts fused");
        with_mode(Mode::Composed, || {
            assert_eq!(mode(), Mode::Composed);
            with_mode(Mode::Fused, || assert_eq!(mode(), Mode::Fused));
            assert_eq!(mode(), Mode::Composed);
            let caught = std::panic::catch_unwind(|| with_mode(Mode::Fused, || panic!("inside")));
            assert!(caught.is_err());
            assert_eq!(mode(), Mode::Composed, "restored after the panic");
        });
        assert_eq!(mode(), Mode::Fused);
        let guard = Mode::Composed.enter();
        assert_eq!(mode(), Mode::Composed);
        drop(guard);
        assert_eq!(mode(), Mode::Fused);
    }

    /// Parts of a kernel that run on the pool's threads take the mode of the thread that called the kernel.
    #[test]
    fn pool_parts_run_in_the_callers_mode() {
        for mine in Mode::BOTH {
            let seen = with_mode(mine, || crate::cpu::par_run(4, |_| (mode(), std::thread::current().id())));
            assert!(seen.iter().all(|(m, _)| *m == mine), "{} caller, parts saw {seen:?}", mine.name());
            let caller = std::thread::current().id();
            assert!(seen[1..].iter().any(|(_, id)| *id != caller), "parts 1.. ran on the pool");
        }
    }

    /// Only f32 CPU tensors take the fused path, in fused mode.
    #[test]
    fn other_dtypes_take_the_composed_path() -> candle_core::Result<()> {
        let f64_t = Tensor::zeros(2, DType::F64, &Device::Cpu)?;
        let f32_t = Tensor::zeros(2, DType::F32, &Device::Cpu)?;
        assert!(!crate::use_fused(&f64_t) && crate::use_fused(&f32_t));
        assert!(!with_mode(Mode::Composed, || crate::use_fused(&f32_t)));
        Ok(())
    }
}
