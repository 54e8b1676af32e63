//! Whether splitting an inference linear's output columns over threads, each running a single-threaded gemm,
//! beats the gemm crate's own threading: 48 ViT-B/32 linears of distinct weights in sequence, interleaved.
//! `cargo run --release -p falcon-kernels --example linear_split`.

use std::time::Instant;

use gemm::{gemm, Parallelism};

fn randn(n: usize, seed: u64) -> Vec<f32> {
    let mut s = seed;
    (0..n)
        .map(|_| {
            s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            ((s >> 40) as f32 / (1u64 << 24) as f32) - 0.5
        })
        .collect()
}

/// `dst [m, n] = x [m, k] @ w_t [k, n]` over columns `c0..c1`.
unsafe fn part(
    dst: *mut f32,
    x: &[f32],
    w_t: &[f32],
    m: usize,
    k: usize,
    n: usize,
    c0: usize,
    c1: usize,
    par: Parallelism,
) {
    unsafe {
        gemm(
            m,
            c1 - c0,
            k,
            dst.add(c0),
            1,
            n as isize,
            false,
            x.as_ptr(),
            1,
            k as isize,
            w_t.as_ptr().add(c0),
            1,
            n as isize,
            0.0,
            1.0,
            false,
            false,
            false,
            par,
        )
    }
}

#[derive(Clone, Copy)]
struct P(*mut f32);
unsafe impl Send for P {}
unsafe impl Sync for P {}

fn main() {
    let m = 150;
    let shapes = [(768, 2304), (768, 768), (768, 3072), (3072, 768)];
    let mut layers = Vec::new();
    for l in 0..12 {
        for (i, &(k, n)) in shapes.iter().enumerate() {
            layers.push((k, n, randn(m * k, l * 10 + i as u64), randn(k * n, 1000 + l * 10 + i as u64)));
        }
    }
    let mut out: Vec<Vec<f32>> = layers.iter().map(|(_, n, _, _)| vec![0f32; m * n]).collect();
    let (mut a, mut b) = (Vec::new(), Vec::new());
    for rep in 0..12 {
        let s = Instant::now();
        for ((k, n, x, w), o) in layers.iter().zip(out.iter_mut()) {
            unsafe { part(o.as_mut_ptr(), x, w, m, *k, *n, 0, *n, Parallelism::Rayon(2)) };
        }
        let ta = s.elapsed().as_secs_f64() * 1e3;
        let s = Instant::now();
        for ((k, n, x, w), o) in layers.iter().zip(out.iter_mut()) {
            let (k, n) = (*k, *n);
            let half = (n / 2).div_ceil(16) * 16;
            let p = P(o.as_mut_ptr());
            std::thread::scope(|sc| {
                sc.spawn(move || {
                    let p = p;
                    unsafe { part(p.0, x, w, m, k, n, half, n, Parallelism::None) }
                });
                unsafe { part(p.0, x, w, m, k, n, 0, half, Parallelism::None) };
            });
        }
        let tb = s.elapsed().as_secs_f64() * 1e3;
        if rep > 0 {
            a.push(ta);
            b.push(tb);
        }
    }
    a.sort_by(f64::total_cmp);
    b.sort_by(f64::total_cmp);
    println!("48 linears: gemm Rayon(2) {:.1} ms, column halves on 2 threads {:.1} ms", a[a.len() / 2], b[b.len() / 2]);
}
