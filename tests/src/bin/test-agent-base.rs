//! `falcon-agent-base` for the integration tests: the real agent program, whose policy may be a double
//! (`--policy-double SPEC`, see `falcon_tests::doubles::ConstantBasePolicy`). Without the flag it is the shipped
//! program unchanged.

use falcon_agent_base::BaseSide;
use falcon_tests::doubles::{take_flag, ConstantBasePolicy};

fn main() -> std::process::ExitCode {
    let mut argv: Vec<std::ffi::OsString> = std::env::args_os().collect();
    match take_flag(&mut argv, "--policy-double") {
        Some(spec) => falcon_agent::cli::main_with::<BaseSide, _, _>(argv, move |_, _| {
            Ok(Box::new(ConstantBasePolicy::parse(&spec)?))
        }),
        None => falcon_agent::cli::main_from::<BaseSide, _, _>(argv),
    }
}
