//! Runs ViT-B/32 image features for three 224x224 views (random weights) repeatedly, for profiling with
//! `perf record`: `cargo run --release -p falcon-clip --example vit_forward -- 10`.

use candle_core::Device;
use falcon_clip::{ClipConfig, ClipModel};
use rand::rngs::StdRng;
use rand::SeedableRng;

fn main() -> anyhow::Result<()> {
    let runs: usize = std::env::args().nth(1).map(|s| s.parse()).transpose()?.unwrap_or(10);
    falcon_kernels::allocator::tune_for_tensors();
    let dev = Device::Cpu;
    let cfg = ClipConfig::vit_b_32();
    let vb = falcon_clip::bench::frozen_random_weights(&dev, |vb| ClipModel::new(vb, &cfg).map(drop))?;
    let model = ClipModel::new(vb, &cfg)?;
    let s = cfg.vision.image_size;
    let pixels = falcon_kernels::randn(&mut StdRng::seed_from_u64(1), (3, 3, s, s), &dev)?;
    model.image_features(&pixels)?;
    let mut ms = Vec::new();
    for _ in 0..runs {
        let t = std::time::Instant::now();
        model.image_features(&pixels)?;
        ms.push(t.elapsed().as_secs_f64() * 1e3);
    }
    ms.sort_by(f64::total_cmp);
    println!("ViT-B/32, 3 views: median {:.1} ms over {runs} runs", ms[runs / 2]);
    Ok(())
}
