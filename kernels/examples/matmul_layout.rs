//! Does candle's matmul care whether the right-hand side is a transposed view? (CLIP's linear layers
//! multiply by `w.t()`.) `cargo run --release -p falcon-kernels --example matmul_layout`.

use std::time::Instant;

use candle_core::{Device, Tensor};

fn time(f: impl Fn() -> candle_core::Result<Tensor>) -> f64 {
    f().unwrap();
    let mut v: Vec<f64> = (0..9)
        .map(|_| {
            let t = Instant::now();
            f().unwrap();
            t.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    v.sort_by(f64::total_cmp);
    v[4]
}

fn main() -> candle_core::Result<()> {
    let dev = Device::Cpu;
    for (m, k, n) in [(150, 768, 3072), (150, 3072, 768), (150, 768, 2304)] {
        let x = Tensor::randn(0f32, 1f32, (m, k), &dev)?;
        let w = Tensor::randn(0f32, 1f32, (n, k), &dev)?; // PyTorch layout [out, in]
        let wt = w.t()?.contiguous()?;
        let view = time(|| x.matmul(&w.t()?));
        let contiguous = time(|| x.matmul(&wt));
        println!("[{m},{k}] x [{k},{n}]: transposed view {view:.2} ms, contiguous {contiguous:.2} ms");
    }
    Ok(())
}
