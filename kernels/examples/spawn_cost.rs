//! What handing a part of a kernel to another thread costs: a scoped thread spawn against rayon's pool.
//! `cargo run --release -p falcon-kernels --example spawn_cost`.

use std::time::Instant;

/// About 2.5 us of work.
fn work(k: u64) -> u64 {
    let mut a = k;
    for i in 0..2000u64 {
        a = std::hint::black_box(a.wrapping_mul(31).wrapping_add(i));
    }
    a
}

fn per_call_us(n: u64, f: impl Fn(u64)) -> f64 {
    let t = Instant::now();
    (0..n).for_each(f);
    t.elapsed().as_secs_f64() * 1e6 / n as f64
}

fn main() {
    let n = 5000;
    let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build().expect("pool");
    let serial = per_call_us(n, |i| {
        work(i);
        work(i + 1);
    });
    let spawn = per_call_us(n, |i| {
        std::thread::scope(|s| {
            s.spawn(|| work(i));
            work(i + 1);
        });
    });
    let pooled = per_call_us(n, |i| {
        pool.in_place_scope(|s| {
            s.spawn(move |_| {
                work(i);
            });
            work(i + 1);
        });
    });
    println!(
        "two 2.5 us parts: serial {serial:.1} us, scoped thread spawn {spawn:.1} us, pooled thread {pooled:.1} us"
    );
}
