//! Fused CPU kernels for candle, with forward and backward.
//!
//! candle's matmul is on par with PyTorch on CPU, but its element-wise ops, composed normalisations and several
//! backward passes are not (and its conv1d weight gradient is wrong for batches larger than one, see `conv`).
//! Every public function here takes the fused path for contiguous-or-not f32 tensors on the CPU in
//! [`Mode::Fused`] (the default) and falls back to the composed candle reference otherwise (CUDA, other
//! dtypes, or a scope in [`Mode::Composed`]: the mode belongs to the calling thread, see [`mode`]). The
//! references are public so tests and benchmarks compare against them.

pub mod activation;
pub mod allocator;
pub mod attention;
pub mod bench;
pub mod conv;
mod cpu;
pub mod film;
pub mod linear;
pub mod mode;
pub mod nn;
pub mod norm;
pub mod packed;
pub mod profile;
pub mod random;
pub mod softmax;
pub mod timing;

pub use activation::{gelu, mish, quick_gelu, relu, silu};
pub use attention::self_attention;
pub use conv::{conv1d, conv2d};
pub use film::film;
pub use linear::{linear, linear_packed, linear_quick_gelu};
pub use norm::{group_norm, layer_norm};
pub use random::randn;
pub use softmax::softmax_last_dim;

pub use mode::{mode, with_mode, Mode, ModeGuard};

/// Whether `t` takes the fused path: f32 on the CPU, with the current thread in [`Mode::Fused`].
pub fn use_fused(t: &candle_core::Tensor) -> bool {
    mode().is_fused() && fusable(t)
}

/// Whether the fused kernels can take `t` at all (f32 on the CPU), whatever the mode.
pub(crate) fn fusable(t: &candle_core::Tensor) -> bool {
    t.device().is_cpu() && t.dtype() == candle_core::DType::F32
}

/// Worker threads the kernels use (the CPUs this process may run on); comparisons run other libraries on
/// as many.
pub fn threads() -> usize {
    cpu::threads()
}
