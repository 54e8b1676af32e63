#![no_main]

use std::path::PathBuf;
use std::sync::OnceLock;

/// One scratch file per fuzzing process (the reader opens paths); tmpfs keeps it fast.
fn scratch() -> &'static PathBuf {
    static PATH: OnceLock<PathBuf> = OnceLock::new();
    PATH.get_or_init(|| std::env::temp_dir().join(format!("falcon-fuzz-episode-{}.mcap", std::process::id())))
}

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    falcon_fuzz::episode::episode_file(data, scratch());
});
