//! Convolutions as im2col + matmul, forward and backward.
//!
//! Why not candle's own conv1d: in candle 0.11 its kernel gradient is wrong for batches larger than one (the
//! backward runs conv1d on transposed, non-contiguous views); see the test `candle_conv1d_weight_grad_is_wrong`.

use candle_core::{self as candle, Tensor};

/// 1-D convolution without bias: `x [B, C_in, T]`, `w [C_out, C_in, K]` -> `[B, C_out, T_out]`.
pub fn conv1d(x: &Tensor, w: &Tensor, padding: usize, stride: usize) -> candle::Result<Tensor> {
    conv1d_reference(x, w, padding, stride)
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
    conv2d_reference(x, w, padding, stride)
}

/// candle's conv2d.
pub fn conv2d_reference(x: &Tensor, w: &Tensor, padding: usize, stride: usize) -> candle::Result<Tensor> {
    x.conv2d(w, padding, stride, 1, 1)
}
