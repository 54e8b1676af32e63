//! How the gemm crate scales over this machine's threads for CLIP's linear shapes, whether splitting the output
//! columns between threads by hand (one single-threaded gemm per thread) scales better, and the crate's
//! `linear` (bias and residual in the gemm) against candle's matmul alone.
//! `cargo run --release -p falcon-kernels --example gemm_split`.

use std::time::Instant;

use gemm::{gemm, Parallelism};

fn median_ms(mut f: impl FnMut()) -> f64 {
    f();
    let mut v: Vec<f64> = (0..11)
        .map(|_| {
            let t = Instant::now();
            f();
            t.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    v.sort_by(f64::total_cmp);
    v[5]
}

/// dst[m, n] (row stride `ld`) += x[m, k] @ w[k, n] (row stride `ldw`).
unsafe fn gemm_into(
    m: usize,
    n: usize,
    k: usize,
    dst: *mut f32,
    ld: usize,
    x: *const f32,
    w: *const f32,
    ldw: usize,
    par: Parallelism,
) {
    gemm(m, n, k, dst, 1, ld as isize, true, x, 1, k as isize, w, 1, ldw as isize, 1.0, 1.0, false, false, false, par)
}

fn main() {
    falcon_kernels::allocator::tune_for_tensors();
    let dev = candle_core::Device::Cpu;
    for (m, k, n, res) in
        [(150, 768, 3072, false), (150, 3072, 768, true), (150, 768, 2304, false), (150, 768, 768, true)]
    {
        let x = candle_core::Tensor::randn(0f32, 1f32, (m, k), &dev).unwrap();
        let wt = candle_core::Tensor::randn(0f32, 1f32, (k, n), &dev).unwrap();
        let b = candle_core::Tensor::randn(0f32, 1f32, n, &dev).unwrap();
        let r = candle_core::Tensor::randn(0f32, 1f32, (m, n), &dev).unwrap();
        let r = res.then_some(&r);
        let fused = median_ms(|| {
            falcon_kernels::linear(&x, &wt, Some(&b), r).unwrap();
        });
        let plain = median_ms(|| {
            x.matmul(&wt).unwrap();
        });
        println!("linear [{m},{k}]x[{k},{n}] residual {res}: fused {fused:.2} ms, candle matmul alone {plain:.2} ms");
    }
    for (m, k, n) in [(150, 768, 3072), (150, 3072, 768), (150, 768, 2304), (150, 768, 768)] {
        let x: Vec<f32> = (0..m * k).map(|i| (i % 7) as f32 * 0.1).collect();
        let w: Vec<f32> = (0..k * n).map(|i| (i % 5) as f32 * 0.1).collect();
        let mut dst = vec![0f32; m * n];
        let flop = 2.0 * (m * k * n) as f64;
        let one = median_ms(|| unsafe {
            gemm_into(m, n, k, dst.as_mut_ptr(), n, x.as_ptr(), w.as_ptr(), n, Parallelism::None)
        });
        let rayon = median_ms(|| unsafe {
            gemm_into(m, n, k, dst.as_mut_ptr(), n, x.as_ptr(), w.as_ptr(), n, Parallelism::Rayon(2))
        });
        let split = median_ms(|| {
            let half = (n / 2).div_ceil(16) * 16;
            let dst_ptr = dst.as_mut_ptr() as usize;
            let (xp, wp) = (x.as_ptr() as usize, w.as_ptr() as usize);
            std::thread::scope(|s| {
                s.spawn(move || unsafe {
                    gemm_into(
                        m,
                        half,
                        k,
                        dst_ptr as *mut f32,
                        n,
                        xp as *const f32,
                        wp as *const f32,
                        n,
                        Parallelism::None,
                    )
                });
                unsafe {
                    gemm_into(
                        m,
                        n - half,
                        k,
                        (dst_ptr as *mut f32).add(half),
                        n,
                        xp as *const f32,
                        (wp as *const f32).add(half),
                        n,
                        Parallelism::None,
                    )
                }
            });
        });
        let g = |ms: f64| flop / ms / 1e6;
        println!(
            "[{m},{k}]x[{k},{n}]: 1 thread {one:.2} ms ({:.0} GFLOP/s), rayon(2) {rayon:.2} ms ({:.0}), column split {split:.2} ms ({:.0})",
            g(one), g(rayon), g(split)
        );
    }
}
