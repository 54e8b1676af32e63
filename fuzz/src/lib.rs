//! Fuzz entry points shared by the libFuzzer targets in `fuzz_targets/` and the proptest suites
//! (`common/tests/fuzz_decoders.rs` and `record/tests/fuzz_reader.rs` include these files by path).

pub mod decoders;
pub mod episode;
