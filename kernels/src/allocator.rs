//! glibc malloc settings for tensor workloads.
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

/// Applies the settings once per process (later calls do nothing). Returns whether glibc accepted them; on
/// other C libraries it does nothing and returns `false`. Programs call it at start-up, before heavy work.
pub fn tune_for_tensors() -> bool {
    static APPLIED: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    *APPLIED.get_or_init(apply)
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
    }
}
