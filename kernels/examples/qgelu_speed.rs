//! Quick GELU over CLIP's fc1 output ([150, 3072]) through the crate's fused kernel (which
//! picks AVX-512 or AVX2 at run time). `cargo run --release -p falcon-kernels --example qgelu_speed`.

use std::time::Instant;

use candle_core::Device;
use rand::{rngs::StdRng, SeedableRng};

fn main() -> candle_core::Result<()> {
    falcon_kernels::allocator::tune_for_tensors();
    let x = falcon_kernels::randn(&mut StdRng::seed_from_u64(1), (150, 3072), &Device::Cpu)?;
    let mut ms = Vec::new();
    for _ in 0..51 {
        let t = Instant::now();
        std::hint::black_box(falcon_kernels::quick_gelu(&x)?);
        ms.push(t.elapsed().as_secs_f64() * 1e3);
    }
    ms.sort_by(f64::total_cmp);
    println!("quick GELU [150, 3072]: {:.3} ms (median of 51)", ms[25]);
    Ok(())
}
