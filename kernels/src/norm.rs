//! Normalisations: GroupNorm over `[B, C, ...]` and LayerNorm over the last axis, both with affine terms.

use candle_core::{self as candle, Tensor, D};

/// GroupNorm: `x [B, C, ...]`, `num_groups` dividing `C`, `gamma`/`beta` `[C]`.
pub fn group_norm(x: &Tensor, num_groups: usize, gamma: &Tensor, beta: &Tensor, eps: f64) -> candle::Result<Tensor> {
    group_norm_reference(x, num_groups, gamma, beta, eps)
}

/// The composed reference (what `candle_nn::GroupNorm` computes).
pub fn group_norm_reference(
    x: &Tensor,
    num_groups: usize,
    gamma: &Tensor,
    beta: &Tensor,
    eps: f64,
) -> candle::Result<Tensor> {
    let dims = x.dims().to_vec();
    if dims.len() < 2 || dims[1] % num_groups != 0 {
        candle::bail!("group_norm: {num_groups} groups do not divide the channels of {dims:?}");
    }
    let (b, c) = (dims[0], dims[1]);
    let xg = x.reshape((b, num_groups, ()))?;
    let mean = xg.mean_keepdim(D::Minus1)?;
    let xc = xg.broadcast_sub(&mean)?;
    let var = xc.sqr()?.mean_keepdim(D::Minus1)?;
    let xn = xc.broadcast_div(&(var + eps)?.sqrt()?)?.reshape(dims.as_slice())?;
    let mut affine_shape = vec![1usize; dims.len()];
    affine_shape[1] = c;
    xn.broadcast_mul(&gamma.reshape(affine_shape.as_slice())?)?.broadcast_add(&beta.reshape(affine_shape.as_slice())?)
}

/// LayerNorm over the last axis: `gamma`/`beta` `[D]`.
pub fn layer_norm(x: &Tensor, gamma: &Tensor, beta: &Tensor, eps: f64) -> candle::Result<Tensor> {
    layer_norm_reference(x, gamma, beta, eps)
}

/// The composed reference (what `candle_nn::LayerNorm` computes).
pub fn layer_norm_reference(x: &Tensor, gamma: &Tensor, beta: &Tensor, eps: f64) -> candle::Result<Tensor> {
    let mean = x.mean_keepdim(D::Minus1)?;
    let xc = x.broadcast_sub(&mean)?;
    let var = xc.sqr()?.mean_keepdim(D::Minus1)?;
    xc.broadcast_div(&(var + eps)?.sqrt()?)?.broadcast_mul(gamma)?.broadcast_add(beta)
}
