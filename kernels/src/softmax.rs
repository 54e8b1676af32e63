//! Softmax over the last axis.

use candle_core::{self as candle, Tensor, D};

/// Softmax over the last axis.
pub fn softmax_last_dim(x: &Tensor) -> candle::Result<Tensor> {
    softmax_reference(x)
}

/// The composed reference: `exp(x - max) / sum`.
pub fn softmax_reference(x: &Tensor) -> candle::Result<Tensor> {
    let max = x.max_keepdim(D::Minus1)?;
    let e = x.broadcast_sub(&max)?.exp()?;
    e.broadcast_div(&e.sum_keepdim(D::Minus1)?)
}
