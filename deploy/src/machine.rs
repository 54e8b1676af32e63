//! A one-line description of the machine, printed with every benchmark.

pub fn describe() -> String {
    let cpuinfo = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
    let field = |name: &str| {
        cpuinfo
            .lines()
            .find(|l| l.split(':').next().is_some_and(|k| k.trim() == name))
            .and_then(|l| l.split(':').nth(1))
    };
    // Same model name, different results: the family and the vector width say which kernels ran.
    let family = match (field("cpu family"), field("model")) {
        (Some(f), Some(m)) => format!(" (family {}, model {})", f.trim(), m.trim()),
        _ => String::new(),
    };
    let cpu = field("model name").map_or("unknown CPU", str::trim);
    let flags: Vec<&str> = field("flags").map(|f| f.split_whitespace().collect()).unwrap_or_default();
    let vector = if flags.contains(&"avx512f") {
        ", AVX-512"
    } else if flags.contains(&"avx2") {
        ", AVX2"
    } else {
        ""
    };
    let cores = std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1);
    let mem_gib = std::fs::read_to_string("/proc/meminfo")
        .ok()
        .and_then(|s| s.lines().next().and_then(|l| l.split_whitespace().nth(1)).and_then(|kb| kb.parse::<f64>().ok()))
        .map(|kb| kb / (1024.0 * 1024.0))
        .unwrap_or(0.0);
    format!(
        "{cpu}{family}{vector}, {cores} cores, {mem_gib:.0} GiB, {} {}",
        std::env::consts::OS,
        std::env::consts::ARCH
    )
}
