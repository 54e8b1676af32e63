use falcon_common::msg::*;
use std::time::Instant;
fn main() {
    let z = Latent {
        seq: 1,
        stamp_ns: 2,
        task_id: "t1".into(),
        model_hash: "0123456789abcdef0123456789abcdef".into(),
        h: (0..LATENT_DIM).map(|i| (i as f32).sin()).collect(),
        rho: vec![0.25; 4],
        progress: 0.5,
    };
    let n = 100_000;
    let t = Instant::now();
    let mut len = 0;
    for _ in 0..n {
        len += falcon_common::encode(&z).unwrap().len();
    }
    println!("encode {:.2} us", t.elapsed().as_secs_f64() * 1e6 / n as f64);
    let b = falcon_common::encode(&z).unwrap();
    let t = Instant::now();
    for _ in 0..n {
        let d: Latent = falcon_common::decode(&b).unwrap();
        len += d.h.len();
    }
    println!("decode {:.2} us", t.elapsed().as_secs_f64() * 1e6 / n as f64);
    let t = Instant::now();
    for _ in 0..n {
        z.validate().unwrap();
    }
    println!("validate {:.2} us {len}", t.elapsed().as_secs_f64() * 1e6 / n as f64);
}
