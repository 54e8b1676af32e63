//! Where the inference linear's time goes beyond the gemm: candle's matmul, the crate's linear with and
//! without bias and residual, and the bare gemm with and without reading the destination, interleaved.
//! `cargo run --release -p falcon-kernels --example linear_overhead`.

use std::time::Instant;

use candle_core::{Device, Tensor};
use gemm::{gemm, Parallelism};

fn main() {
    falcon_kernels::allocator::tune_for_tensors();
    let dev = Device::Cpu;
    for (m, k, n) in [(150, 768, 3072), (150, 3072, 768), (150, 768, 768)] {
        let x = Tensor::randn(0f32, 1f32, (m, k), &dev).unwrap();
        let wt = Tensor::randn(0f32, 1f32, (k, n), &dev).unwrap();
        let b = Tensor::randn(0f32, 1f32, n, &dev).unwrap();
        let r = Tensor::randn(0f32, 1f32, (m, n), &dev).unwrap();
        let xs = x.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        let ws = wt.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        let mut dst = vec![0f32; m * n];
        let raw = |dst: &mut Vec<f32>, read: bool| unsafe {
            gemm(
                m,
                n,
                k,
                dst.as_mut_ptr(),
                1,
                n as isize,
                read,
                xs.as_ptr(),
                1,
                k as isize,
                ws.as_ptr(),
                1,
                n as isize,
                if read { 1.0 } else { 0.0 },
                1.0,
                false,
                false,
                false,
                Parallelism::Rayon(2),
            )
        };
        let names =
            ["candle matmul", "linear", "linear+bias", "linear+bias+res", "gemm", "gemm read dst", "alloc+gemm"];
        let mut t: Vec<Vec<f64>> = vec![Vec::new(); names.len()];
        for rep in 0..31 {
            for (i, times) in t.iter_mut().enumerate() {
                let s = Instant::now();
                match i {
                    0 => drop(x.matmul(&wt).unwrap()),
                    1 => drop(falcon_kernels::linear(&x, &wt, None, None).unwrap()),
                    2 => drop(falcon_kernels::linear(&x, &wt, Some(&b), None).unwrap()),
                    3 => drop(falcon_kernels::linear(&x, &wt, Some(&b), Some(&r)).unwrap()),
                    4 => raw(&mut dst, false),
                    5 => raw(&mut dst, true),
                    _ => {
                        let mut d = vec![0f32; m * n];
                        raw(&mut d, true);
                        drop(d)
                    }
                }
                if rep > 0 {
                    times.push(s.elapsed().as_secs_f64() * 1e3);
                }
            }
        }
        print!("[{m},{k}]x[{k},{n}]:");
        for (name, mut v) in names.iter().zip(t) {
            v.sort_by(f64::total_cmp);
            print!("  {name} {:.2}", v[v.len() / 2]);
        }
        println!(" ms");
    }
}
