//! The packed-weight linear (`falcon_kernels::linear_packed`: weights packed at load, a microkernel that
//! prefetches the next panel) against the gemm-crate linear (`falcon_kernels::linear`: output columns split
//! over threads) on ViT-B/32's 48 linears of distinct weights over 3 views (150 tokens), interleaved.
//! `cargo run --release -p falcon-kernels --example packed_kernel`.

use std::time::Instant;

use candle_core::{Device, Tensor};
use falcon_kernels::packed::PackedWeight;
use rand::{rngs::StdRng, SeedableRng};

fn main() -> candle_core::Result<()> {
    falcon_kernels::allocator::tune_for_tensors();
    let (m, dev) = (150, Device::Cpu);
    let mut rng = StdRng::seed_from_u64(1);
    let mut layers: Vec<(Tensor, Tensor, Option<PackedWeight>)> = Vec::new();
    for _ in 0..12 {
        for (k, n) in [(768, 2304), (768, 768), (768, 3072), (3072, 768)] {
            let x = falcon_kernels::randn(&mut rng, (m, k), &dev)?;
            let w_t = falcon_kernels::randn(&mut rng, (k, n), &dev)?;
            let packed = PackedWeight::pack(&w_t)?;
            layers.push((x, w_t, packed));
        }
    }
    if layers[0].2.is_none() {
        println!("no AVX-512 on this CPU: the packed kernel does not run");
        return Ok(());
    }
    let (mut gemm, mut packed) = (Vec::new(), Vec::new());
    for rep in 0..21 {
        let t = Instant::now();
        for (x, w_t, _) in &layers {
            falcon_kernels::linear(x, w_t, None, None)?;
        }
        let g = t.elapsed().as_secs_f64() * 1e3;
        let t = Instant::now();
        for (x, _, p) in &layers {
            falcon_kernels::linear_packed(x, p.as_ref().expect("packed"), None, None, false)?;
        }
        let p = t.elapsed().as_secs_f64() * 1e3;
        if rep > 0 {
            gemm.push(g);
            packed.push(p);
        }
    }
    gemm.sort_by(f64::total_cmp);
    packed.sort_by(f64::total_cmp);
    let (g, p) = (gemm[gemm.len() / 2], packed[packed.len() / 2]);
    println!("48 ViT-B/32 linears, 150 tokens: gemm crate {g:.1} ms, packed {p:.1} ms (medians; {:.2}x)", g / p);
    Ok(())
}
