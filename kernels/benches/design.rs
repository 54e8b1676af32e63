//! The measurements behind the kernels' design choices (what the source comments cite), each printed with
//! the machine it ran on. Medians, alternatives interleaved call by call (`falcon_kernels::timing`).
//!
//! `cargo bench -p falcon-kernels --bench design [-- SECTION...]`, sections: spawn, layout, linear, split,
//! packed, qgelu (all when none is named). The per-op and whole-workload comparisons against the composed
//! references and PyTorch are `falcon bench kernels`.

use candle_core::{Device, Result, Tensor};
use falcon_kernels::packed::PackedWeight;
use falcon_kernels::timing::{machine, median_ms, median_ms_interleaved};
use gemm::Parallelism;
use rand::{rngs::StdRng, SeedableRng};

const RUNS: usize = 11;

/// A section's name (what `-- NAME` selects) and what it measures.
type Section = (&'static str, fn() -> Result<()>);

/// ViT-B/32's linear shapes over 3 views (150 tokens): qkv, out projection, fc1, fc2.
const VIT_LINEARS: [(usize, usize); 4] = [(768, 2304), (768, 768), (768, 3072), (3072, 768)];
const TOKENS: usize = 150;

fn main() -> Result<()> {
    let asked: Vec<String> = std::env::args().skip(1).filter(|a| !a.starts_with("--")).collect();
    let sections: [Section; 6] = [
        ("spawn", spawn),
        ("layout", layout),
        ("linear", linear),
        ("split", split),
        ("packed", packed),
        ("qgelu", qgelu),
    ];
    falcon_kernels::allocator::tune_for_tensors();
    println!("machine: {}; medians of {RUNS} runs after a warm-up", machine());
    for (name, section) in sections {
        if asked.is_empty() || asked.iter().any(|a| name.contains(a.as_str())) {
            println!("\n[{name}]");
            section()?;
        }
    }
    Ok(())
}

fn randn(rng: &mut StdRng, shape: (usize, usize)) -> Result<Tensor> {
    falcon_kernels::randn(rng, shape, &Device::Cpu)
}

fn gflops(m: usize, k: usize, n: usize, ms: f64) -> f64 {
    2.0 * (m * k * n) as f64 / ms / 1e6
}

/// `dst [m, n] = x [m, k] @ w [k, n]` (all row-major) by the gemm crate, `read_dst` adding to `dst`.
fn raw_gemm(
    dst: &mut [f32],
    x: &[f32],
    w: &[f32],
    (m, k, n): (usize, usize, usize),
    read_dst: bool,
    par: Parallelism,
) -> Result<()> {
    assert!(dst.len() >= m * n && x.len() >= m * k && w.len() >= k * n);
    let alpha = if read_dst { 1.0 } else { 0.0 };
    // SAFETY: the three buffers hold the row-major matrices (asserted above); strides are theirs.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst.as_mut_ptr(),
            1,
            n as isize,
            read_dst,
            x.as_ptr(),
            1,
            k as isize,
            w.as_ptr(),
            1,
            n as isize,
            alpha,
            1.0,
            false,
            false,
            false,
            par,
        )
    };
    Ok(())
}

/// What handing a part of a kernel to another thread costs: a scoped thread spawn against a pooled thread
/// (`cpu::par_run` uses a pool).
fn spawn() -> Result<()> {
    // About 2.5 us of work.
    fn work(k: u64) -> u64 {
        (0..2000u64).fold(k, |a, i| std::hint::black_box(a.wrapping_mul(31).wrapping_add(i)))
    }
    const CALLS: u32 = 2000;
    let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build().expect("a one-thread pool");
    let mut serial = || {
        (0..CALLS as u64).for_each(|i| {
            std::hint::black_box((work(i), work(i + 1)));
        });
        Ok(())
    };
    let mut spawned = || {
        for i in 0..CALLS as u64 {
            std::thread::scope(|s| {
                s.spawn(|| work(i));
                work(i + 1);
            });
        }
        Ok(())
    };
    let mut pooled = || {
        for i in 0..CALLS as u64 {
            pool.in_place_scope(|s| {
                s.spawn(move |_| {
                    std::hint::black_box(work(i));
                });
                work(i + 1);
            });
        }
        Ok(())
    };
    let per_call = |ms: f64| ms * 1e3 / CALLS as f64;
    let [a, b, c] = median_ms_interleaved::<candle_core::Error, 3>(RUNS, [&mut serial, &mut spawned, &mut pooled])?;
    println!(
        "two 2.5 us parts per call: serial {:.1} us, scoped thread spawn {:.1} us, pooled thread {:.1} us",
        per_call(a),
        per_call(b),
        per_call(c)
    );
    Ok(())
}

/// Whether candle's matmul cares that the right-hand side is a transposed view (PyTorch's `[out, in]`
/// weights): why `nn::Linear` keeps `W^T` contiguous.
fn layout() -> Result<()> {
    let mut rng = StdRng::seed_from_u64(1);
    for (k, n) in [VIT_LINEARS[2], VIT_LINEARS[3], VIT_LINEARS[0]] {
        let x = randn(&mut rng, (TOKENS, k))?;
        let w = randn(&mut rng, (n, k))?;
        let wt = w.t()?.contiguous()?;
        let [view, contiguous] =
            median_ms_interleaved(RUNS, [&mut || x.matmul(&w.t()?).map(drop), &mut || x.matmul(&wt).map(drop)])?;
        println!("[{TOKENS},{k}] x [{k},{n}]: transposed view {view:.2} ms, contiguous {contiguous:.2} ms");
    }
    Ok(())
}

/// Where the inference linear's time goes beyond the gemm: candle's matmul, the crate's linear with and
/// without bias and residual, and the bare gemm writing or adding to its destination.
fn linear() -> Result<()> {
    let mut rng = StdRng::seed_from_u64(2);
    let par = Parallelism::Rayon(falcon_kernels::threads());
    for (k, n) in [VIT_LINEARS[2], VIT_LINEARS[3], VIT_LINEARS[1]] {
        let m = TOKENS;
        let (x, wt) = (randn(&mut rng, (m, k))?, randn(&mut rng, (k, n))?);
        let (b, r) = (falcon_kernels::randn(&mut rng, n, &Device::Cpu)?, randn(&mut rng, (m, n))?);
        let xs = x.flatten_all()?.to_vec1::<f32>()?;
        let ws = wt.flatten_all()?.to_vec1::<f32>()?;
        let mut dst = vec![0f32; m * n];
        let dst = std::cell::RefCell::new(&mut dst);
        let lin = |bias, res| falcon_kernels::linear(&x, &wt, bias, res).map(drop);
        let times = median_ms_interleaved(
            RUNS,
            [
                &mut || x.matmul(&wt).map(drop),
                &mut || lin(None, None),
                &mut || lin(Some(&b), None),
                &mut || lin(Some(&b), Some(&r)),
                &mut || raw_gemm(&mut dst.borrow_mut(), &xs, &ws, (m, k, n), false, par),
                &mut || raw_gemm(&mut dst.borrow_mut(), &xs, &ws, (m, k, n), true, par),
            ],
        )?;
        let names = ["candle matmul", "linear", "+bias", "+bias+residual", "bare gemm", "gemm adding to dst"];
        let row: Vec<String> = names.iter().zip(times).map(|(name, ms)| format!("{name} {ms:.2}")).collect();
        println!("[{m},{k}]x[{k},{n}] ms: {}", row.join(", "));
    }
    Ok(())
}

/// Splitting an inference linear's output columns over threads, each a single-threaded gemm (what
/// `falcon_kernels::linear` does), against the gemm crate's own threading and one thread: per shape, and over
/// ViT-B/32's 48 linears of distinct weights in sequence (weights streamed from memory, as in a forward).
fn split() -> Result<()> {
    let mut rng = StdRng::seed_from_u64(3);
    let threads = falcon_kernels::threads();
    let mut layers = Vec::new();
    for _ in 0..12 {
        for (k, n) in VIT_LINEARS {
            layers.push((k, n, randn(&mut rng, (TOKENS, k))?, randn(&mut rng, (k, n))?));
        }
    }
    let host = |t: &Tensor| t.flatten_all()?.to_vec1::<f32>();
    let raw: Vec<(Vec<f32>, Vec<f32>)> =
        layers.iter().map(|(_, _, x, w)| Ok((host(x)?, host(w)?))).collect::<Result<_>>()?;
    let mut out: Vec<Vec<f32>> = layers.iter().map(|(_, n, _, _)| vec![0f32; TOKENS * n]).collect();
    let out = std::cell::RefCell::new(&mut out);
    // Per shape: one of each linear, GFLOP/s.
    for (i, (k, n)) in VIT_LINEARS.into_iter().enumerate() {
        let (xs, ws) = &raw[i];
        let mut dst = vec![0f32; TOKENS * n];
        let dst = std::cell::RefCell::new(&mut dst);
        let (x, wt) = (&layers[i].2, &layers[i].3);
        let shape = (TOKENS, k, n);
        let [one, pooled, columns] = median_ms_interleaved(
            RUNS,
            [
                &mut || raw_gemm(&mut dst.borrow_mut(), xs, ws, shape, false, Parallelism::None),
                &mut || raw_gemm(&mut dst.borrow_mut(), xs, ws, shape, false, Parallelism::Rayon(threads)),
                &mut || falcon_kernels::linear(x, wt, None, None).map(drop),
            ],
        )?;
        let g = |ms| gflops(TOKENS, k, n, ms);
        println!(
            "[{TOKENS},{k}]x[{k},{n}]: 1 thread {one:.2} ms ({:.0} GFLOP/s), gemm's threading on {threads} {pooled:.2} ms ({:.0}), column split {columns:.2} ms ({:.0})",
            g(one),
            g(pooled),
            g(columns)
        );
    }
    let [pooled, columns] = median_ms_interleaved::<candle_core::Error, 2>(
        RUNS,
        [
            &mut || {
                let mut out = out.borrow_mut();
                for (((k, n, _, _), (xs, ws)), dst) in layers.iter().zip(&raw).zip(out.iter_mut()) {
                    raw_gemm(dst, xs, ws, (TOKENS, *k, *n), false, Parallelism::Rayon(threads))?;
                }
                Ok(())
            },
            &mut || {
                for (_, _, x, wt) in &layers {
                    falcon_kernels::linear(x, wt, None, None)?;
                }
                Ok(())
            },
        ],
    )?;
    println!("48 ViT-B/32 linears in sequence: gemm's threading {pooled:.1} ms, column split {columns:.1} ms");
    Ok(())
}

/// The packed-weight linear (weights packed at load, a microkernel that prefetches the next panel) against
/// the gemm-crate linear on ViT-B/32's 48 linears of distinct weights.
fn packed() -> Result<()> {
    let mut rng = StdRng::seed_from_u64(4);
    let mut layers = Vec::new();
    for _ in 0..12 {
        for (k, n) in VIT_LINEARS {
            let (x, w_t) = (randn(&mut rng, (TOKENS, k))?, randn(&mut rng, (k, n))?);
            let Some(packed) = PackedWeight::pack(&w_t)? else {
                println!("no AVX-512 on this CPU: the packed kernel does not run");
                return Ok(());
            };
            layers.push((x, w_t, packed));
        }
    }
    let [plain, packed] = median_ms_interleaved(
        RUNS,
        [
            &mut || layers.iter().try_for_each(|(x, w_t, _)| falcon_kernels::linear(x, w_t, None, None).map(drop)),
            &mut || {
                layers.iter().try_for_each(|(x, _, p)| falcon_kernels::linear_packed(x, p, None, None, false).map(drop))
            },
        ],
    )?;
    println!(
        "48 ViT-B/32 linears, {TOKENS} tokens: gemm crate {plain:.1} ms, packed {packed:.1} ms ({:.2}x)",
        plain / packed
    );
    Ok(())
}

/// Quick GELU over CLIP's fc1 output through the fused kernel (AVX-512 or AVX2, picked at run time).
fn qgelu() -> Result<()> {
    let x = randn(&mut StdRng::seed_from_u64(5), (TOKENS, 3072))?;
    let ms = median_ms(RUNS, || falcon_kernels::quick_gelu(&x).map(drop))?;
    println!("quick GELU [{TOKENS}, 3072]: {ms:.3} ms");
    Ok(())
}
