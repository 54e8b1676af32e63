//! Seeded Gaussian noise (candle's CPU generator cannot be seeded).

use candle_core::{self as candle, Device, Shape, Tensor};
use rand::Rng;

/// Standard-normal tensor drawn from `rng`.
pub fn randn<R: Rng + ?Sized, S: Into<Shape>>(rng: &mut R, shape: S, device: &Device) -> candle::Result<Tensor> {
    let shape = shape.into();
    let n = shape.elem_count();
    let mut v = Vec::with_capacity(n + 1);
    while v.len() < n {
        // Box-Muller: two normals from two uniforms in (0, 1].
        let u1: f32 = 1.0 - rng.random::<f32>();
        let u2: f32 = rng.random::<f32>();
        let r = (-2.0 * u1.ln()).sqrt();
        let a = std::f32::consts::TAU * u2;
        v.push(r * a.cos());
        v.push(r * a.sin());
    }
    v.truncate(n);
    Tensor::from_vec(v, shape, device)
}
