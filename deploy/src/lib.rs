//! The `falcon` command: operator and deployment tools around the three programs.

pub mod bench_latency;
pub mod cli;
pub mod machine;
pub mod tools;
