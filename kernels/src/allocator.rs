//! glibc malloc settings (and candle's worker spinning) for tensor workloads.
//!
//! Every candle op allocates its output, and the large ones (attention scores, MLP activations, im2col
//! columns: 0.5-30 MB) land above glibc's mmap threshold or at the top of the heap, which glibc hands back to
//! the kernel as soon as they are freed. The next step then page-faults the same amount of fresh memory and the
//! kernel zeroes it: in a CLIP ViT-B/32 forward that was about 15% of the time (`clear_page_erms` under
//! `Tensor::contiguous` in `perf`). Keeping freed memory in the heap makes the steady state fault-free.

/// Largest request served from the heap rather than its own mapping (glibc's ceiling on 64-bit).
pub const MMAP_THRESHOLD: usize = 32 << 20;
/// Free memory kept at the top of the heap before glibc trims it.
pub const TRIM_THRESHOLD: usize = 512 << 20;

/// How many `pause` rounds candle's element-wise worker spins after each op before it parks (candle's default
/// is 25,000, about a millisecond). On a machine with as many cores as worker threads, that spinning takes the
/// core from the gemm and fused-kernel threads that run next: a training step spent 8% of its CPU time in it
/// (`perf`), and 100 rounds cut its CPU time by about 10% (`policy/examples/train_step.rs`).
pub const CANDLE_SPIN_LIMIT: u32 = 100;

/// Applies the settings once per process (later calls do nothing). Returns whether glibc accepted them; on
/// other C libraries it does nothing and returns `false`. Programs call it at start-up, before heavy work and
/// before other threads start: it also sets `CANDLE_BARRIER_POOL_SPIN_LIMIT` (unless the environment already
/// does), which candle reads when its first element-wise op builds its worker pool.
pub fn tune_for_tensors() -> bool {
    static APPLIED: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    *APPLIED.get_or_init(|| {
        if std::env::var_os("CANDLE_BARRIER_POOL_SPIN_LIMIT").is_none() {
            std::env::set_var("CANDLE_BARRIER_POOL_SPIN_LIMIT", CANDLE_SPIN_LIMIT.to_string());
        }
        apply()
    })
}

#[cfg(all(target_os = "linux", target_env = "gnu"))]
fn apply() -> bool {
    // SAFETY: mallopt only changes allocator parameters; glibc serialises it against concurrent malloc calls.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, MMAP_THRESHOLD as libc::c_int) == 1
            && libc::mallopt(libc::M_TRIM_THRESHOLD, TRIM_THRESHOLD as libc::c_int) == 1
            && libc::mallopt(libc::M_TOP_PAD, (16 << 20) as libc::c_int) == 1
    }
}

#[cfg(not(all(target_os = "linux", target_env = "gnu")))]
fn apply() -> bool {
    false
}

#[cfg(test)]
mod tests {
    #[test]
    fn glibc_accepts_the_settings() {
        let applied = super::tune_for_tensors();
        if cfg!(all(target_os = "linux", target_env = "gnu")) {
            assert!(applied, "mallopt refused a setting");
        } else {
            assert!(!applied);
        }
        assert_eq!(super::tune_for_tensors(), applied, "idempotent");
        assert!(std::env::var("CANDLE_BARRIER_POOL_SPIN_LIMIT").is_ok(), "the spin limit is set");
    }
}
