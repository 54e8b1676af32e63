//! FiLM conditioning: `x * scale + bias` with per-sample, per-channel `scale` and `bias`.

use candle_core::{self as candle, Tensor};

/// `x [B, C, ...]`, `scale`/`bias` `[B, C]` -> `x * scale + bias` broadcast over the trailing axes.
pub fn film(x: &Tensor, scale: &Tensor, bias: &Tensor) -> candle::Result<Tensor> {
    film_reference(x, scale, bias)
}

/// The composed reference: two broadcast ops.
pub fn film_reference(x: &Tensor, scale: &Tensor, bias: &Tensor) -> candle::Result<Tensor> {
    let (b, c) = scale.dims2()?;
    let mut shape = vec![1usize; x.rank()];
    shape[0] = b;
    shape[1] = c;
    x.broadcast_mul(&scale.reshape(shape.as_slice())?)?.broadcast_add(&bias.reshape(shape.as_slice())?)
}
