//! Fused CPU kernels for candle, with forward and backward.
//!
//! candle's matmul is on par with PyTorch on CPU, but its element-wise ops, composed normalisations and several
//! backward passes are not (and its conv1d weight gradient is wrong for batches larger than one, see `conv`).
//! Every public function here takes the fused path for contiguous-or-not f32 tensors on the CPU when fused
//! kernels are enabled (the default) and falls back to the composed candle reference otherwise (CUDA, other
//! dtypes, or `set_fused(false)` for benchmarks). The references are public so tests and benchmarks compare
//! against them.

pub mod activation;
pub mod allocator;
pub mod attention;
pub mod bench;
pub mod conv;
mod cpu;
pub mod film;
pub mod linear;
pub mod nn;
pub mod norm;
pub mod packed;
pub mod profile;
pub mod random;
pub mod softmax;

pub use activation::{gelu, mish, quick_gelu, relu, silu};
pub use attention::self_attention;
pub use conv::{conv1d, conv2d};
pub use film::film;
pub use linear::{linear, linear_packed, linear_quick_gelu};
pub use norm::{group_norm, layer_norm};
pub use random::randn;
pub use softmax::softmax_last_dim;

use std::sync::atomic::{AtomicBool, Ordering};

static FUSED: AtomicBool = AtomicBool::new(true);

/// Switch the fused CPU kernels on or off process-wide (benchmarks compare both in one run).
pub fn set_fused(on: bool) {
    FUSED.store(on, Ordering::Relaxed);
}

/// Whether `t` takes the fused path: f32 on the CPU with fused kernels enabled.
pub fn use_fused(t: &candle_core::Tensor) -> bool {
    FUSED.load(Ordering::Relaxed) && t.device().is_cpu() && t.dtype() == candle_core::DType::F32
}

/// Whether fused kernels are switched on (they still apply only to f32 CPU tensors).
pub fn fused_enabled() -> bool {
    FUSED.load(Ordering::Relaxed)
}
